//! The learner end to end on a task small enough to learn in a test: a point mass in the square
//! [−1, 1]², moved by velocity commands, that must reach the corner region x > 0.6, y > 0.6
//! (a sparse main reward) with the help of two dense auxiliary intentions, "go right" and
//! "go up". Reaching it from the start takes at least 10 full-speed steps of the 40; a random walk's
//! spread over 40 steps is about 0.36 per axis, so a random policy almost never gets there.

use learner::backend::CpuTrain;
use learner::nets::{CriticNetConfig, PolicyNetConfig};
use learner::replay::{Replay, Transition};
use learner::scheduler::{Scheduler, SchedulerConfig};
use learner::{ActMode, Agent, Dims, LearnerConfig, PolicySnapshot, UpdateMetrics};
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};

const STEPS: usize = 40;
const SEGMENTS: usize = 2;
const TASKS: usize = 3;
/// Index of the main task.
const GOAL: usize = 2;
const DIMS: Dims = Dims { observation: 2, action: 2 };

/// `[right, up, goal]` rewards at a position.
fn rewards(p: [f32; 2]) -> Vec<f32> {
    let goal = p[0] > 0.5 && p[1] > 0.5;
    vec![(p[0] + 1.0) / 2.0, (p[1] + 1.0) / 2.0, if goal { 1.0 } else { 0.0 }]
}

fn step(p: [f32; 2], action: &[f32]) -> [f32; 2] {
    let mv = |x: f32, a: f32| (x + 0.1 * a.clamp(-1.0, 1.0)).clamp(-1.0, 1.0);
    [mv(p[0], action[0]), mv(p[1], action[1])]
}

fn start(rng: &mut impl Rng) -> [f32; 2] {
    [-0.5 + rng.random_range(-0.1..0.1), -0.5 + rng.random_range(-0.1..0.1)]
}

fn small_config() -> LearnerConfig {
    LearnerConfig {
        tasks: TASKS,
        policy: PolicyNetConfig {
            torso: vec![64, 64],
            component_hidden: vec![32],
            components: 3,
            categorical_hidden: vec![32],
            ..PolicyNetConfig::default()
        },
        critic: CriticNetConfig { torso: vec![64, 64], head_hidden: vec![32] },
        batch_segments: 32,
        segment_length: 4,
        discount: 0.95,
        learning_rate: 1e-3,
        target_period: 100,
        min_replay: 400,
        replay_capacity: 100_000,
        ..LearnerConfig::sacx(TASKS)
    }
}

/// An agent with the replay it learns from, as a training loop holds them.
struct Learning {
    agent: Agent<CpuTrain>,
    replay: Replay,
    rng: SmallRng,
}

impl Learning {
    fn new(config: LearnerConfig, seed: u64) -> Self {
        let replay = Replay::new(config.replay_capacity);
        Self { agent: Agent::new(config, DIMS, seed).unwrap(), replay, rng: SmallRng::seed_from_u64(seed + 1000) }
    }

    fn observe(&mut self, transition: Transition) {
        transition.check(DIMS, TASKS).unwrap();
        self.replay.push(transition);
    }

    /// One update, once replay holds `min_replay` transitions.
    fn update(&mut self) -> Option<UpdateMetrics> {
        let c = self.agent.config();
        if self.replay.len() < c.min_replay {
            return None;
        }
        let batch = self.replay.sample(c.batch_segments, c.segment_length, &mut self.rng)?;
        Some(self.agent.update(&batch).unwrap())
    }
}

/// Random-policy episodes, to fill a replay.
fn random_episodes(agent: &mut Learning, episodes: u64, rng: &mut SmallRng) {
    for episode in 0..episodes {
        let mut p = start(rng);
        for t in 0..STEPS {
            let action = vec![rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)];
            let next = step(p, &action);
            let transition = Transition {
                episode,
                observation: p.to_vec(),
                action,
                // The uniform density on the box.
                log_behaviour: -(4.0f32).ln(),
                rewards: rewards(next),
                terminal: false,
                last: t + 1 == STEPS,
                next_observation: next.to_vec(),
            };
            agent.observe(transition);
            p = next;
        }
    }
}

/// Runs one episode with the agent acting (sampled) under the scheduler's intentions, storing
/// every transition and updating once per step; the scheduler learns from the main task's
/// return in each segment.
fn train_episode(agent: &mut Learning, scheduler: &mut Scheduler, episode: u64, rng: &mut SmallRng) {
    let mut p = start(rng);
    let mut sequence = Vec::new();
    let mut segment_returns = vec![0.0; SEGMENTS];
    for t in 0..STEPS {
        let segment = t * SEGMENTS / STEPS;
        if sequence.len() == segment {
            sequence.push(scheduler.choose(&sequence, rng));
        }
        let acted = agent.agent.act(&p, sequence[segment], ActMode::Sample).unwrap();
        let next = step(p, &acted.action);
        let r = rewards(next);
        segment_returns[segment] += r[GOAL] as f64;
        agent.observe(Transition {
            episode,
            observation: p.to_vec(),
            action: acted.action,
            log_behaviour: acted.log_prob,
            rewards: r,
            terminal: false,
            last: t + 1 == STEPS,
            next_observation: next.to_vec(),
        });
        agent.update();
        p = next;
    }
    scheduler.update(&sequence, &segment_returns);
}

/// Of `episodes` fixed starts, how many reach the goal within the episode under `policy`.
fn successes(episodes: u64, mut policy: impl FnMut([f32; 2]) -> Vec<f32>) -> usize {
    let mut rng = SmallRng::seed_from_u64(777);
    (0..episodes)
        .filter(|_| {
            let mut p = start(&mut rng);
            (0..STEPS).any(|_| {
                p = step(p, &policy(p));
                rewards(p)[GOAL] > 0.0
            })
        })
        .count()
}

#[test]
fn sac_x_with_rhpo_learns_to_reach_the_goal_and_a_random_policy_does_not() {
    let mut agent = Learning::new(small_config(), 3);
    let mut scheduler = Scheduler::new(SchedulerConfig { segments: SEGMENTS, ..SchedulerConfig::sac_q(TASKS) });
    let mut rng = SmallRng::seed_from_u64(4);
    let mut random_rng = SmallRng::seed_from_u64(5);
    let random = successes(20, |_| vec![random_rng.random_range(-1.0..1.0), random_rng.random_range(-1.0..1.0)]);
    let mut learned = 0;
    let t0 = std::time::Instant::now();
    for episode in 0..150 {
        train_episode(&mut agent, &mut scheduler, episode, &mut rng);
        if episode % 10 == 9 {
            let snapshot = agent.agent.snapshot().unwrap();
            let mut unused = SmallRng::seed_from_u64(0);
            learned = successes(20, |p| snapshot.act(&p, GOAL, ActMode::Mean, &mut unused).unwrap().action);
            eprintln!(
                "episode {}: {learned}/20 reach the goal, {} updates, {:?}",
                episode + 1,
                agent.agent.updates(),
                t0.elapsed()
            );

            if learned >= 18 {
                break;
            }
        }
    }
    eprintln!("random policy: {random}/20");
    assert!(learned >= 18, "the goal policy reached the goal from {learned} of 20 starts");
    assert!(random <= 2, "a random policy reached the goal from {random} of 20 starts: the task is too easy");
}

/// A one-step bandit whose every task pays 1 only for actions within 0.1 of 0.8 in both
/// dimensions (a target a policy sampling around its starting mean of about 0 with σ = 0.5
/// hits about once in 500 draws), learned from replay alone: 200 expert steps at 0.8 with
/// noise of σ = 0.03 and 200 uniformly random steps. The goal policy's mean after `updates`,
/// and the goal task's E-step weight on the replayed actions, averaged over the last 100 updates.
fn bandit(e_step_taken_action: bool, updates: usize, seed: u64) -> (Vec<f32>, f64) {
    const SIGMA: f32 = 0.03;
    let pays = |a: &[f32]| a.iter().all(|x| (x - 0.8).abs() < 0.1);
    let config = LearnerConfig { e_step_taken_action, segment_length: 1, min_replay: 1, ..small_config() };
    let mut agent = Learning::new(config, seed);
    let mut rng = SmallRng::seed_from_u64(seed + 1);
    let normal = rand_distr::Normal::new(0.0f32, SIGMA).unwrap();
    for episode in 0..400 {
        let (action, log_behaviour) = if episode % 2 == 0 {
            let noise = [rng.sample(normal), rng.sample(normal)];
            let log_density = noise.iter().map(|z| -0.5 * (z / SIGMA).powi(2) - SIGMA.ln() - 0.918_938_5).sum();
            (vec![0.8 + noise[0], 0.8 + noise[1]], log_density)
        } else {
            (vec![rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)], -(4.0f32).ln())
        };
        let reward = if pays(&action) { 1.0 } else { 0.0 };
        agent.observe(Transition {
            episode,
            observation: vec![0.0, 0.0],
            rewards: vec![reward; TASKS],
            action,
            log_behaviour,
            terminal: true,
            last: true,
            next_observation: vec![0.0, 0.0],
        });
    }
    let late = updates.min(100);
    let mut late_weight = 0.0;
    for update in 0..updates {
        let metrics = agent.update().expect("replay is full enough");
        if update >= updates - late {
            late_weight += metrics.taken_action_weight[GOAL] / late as f64;
        }
    }
    let snapshot = agent.agent.snapshot().unwrap();
    let mean = snapshot.act(&[0.0, 0.0], GOAL, ActMode::Mean, &mut SmallRng::seed_from_u64(0)).unwrap().action;
    (mean, late_weight)
}

#[test]
fn replayed_actions_in_the_e_step_pull_the_policy_to_a_good_action_it_rarely_samples() {
    // Both move towards the expert's action (the critic's values rise towards it), at the pace
    // the means' trust region allows; the replayed actions move the policy further in the same
    // updates. Measured (seeds 31, 41, 51, 800 updates): nearer 0.8 in every dimension with
    // them, by 0.02 to 0.07; 0.80 from [0.8, 0.8] against 0.90 for seed 31.
    let distance = |mean: &[f32]| mean.iter().map(|x| (x - 0.8).powi(2)).sum::<f32>().sqrt();
    let ((with, weight), (without, no_weight)) = (bandit(true, 800, 31), bandit(false, 800, 31));
    eprintln!("the goal policy's mean after 800 updates: {with:?} with the replayed actions, {without:?} without");
    assert!(
        distance(&with) < distance(&without) - 0.05,
        "with the replayed actions the mean {with:?} is not nearer the expert's [0.8, 0.8] than {without:?}"
    );
    // Half the replayed actions pay where the policy's samples rarely do: the E-step gives the
    // replayed action more than a uniform share of each state's weight, and updates.csv says so
    // (measured for seed 31: 0.083 against a uniform 0.048).
    let uniform = 1.0 / (small_config().action_samples + 1) as f64;
    eprintln!("the replayed action's E-step weight over the last 100 updates: {weight:.4} (uniform {uniform:.4})");
    assert!(weight > 1.5 * uniform, "the replayed actions took {weight} of the E-step's weight, uniform is {uniform}");
    assert_eq!(no_weight, 0.0, "without the option the replayed action is not weighed");
}

#[test]
fn the_lagrangian_holds_every_kl_near_its_bound_without_stalling_the_policy() {
    // The paper's learning rate and bounds, on random-policy data with dense rewards; nothing
    // but the multipliers holds the policy back.
    let config = LearnerConfig { learning_rate: 3e-4, ..small_config() };
    let bounds = [config.epsilon_categorical, config.epsilon_mean, config.epsilon_std];
    let period = config.target_period as usize;
    let mut agent = Learning::new(config, 8);
    let mut rng = SmallRng::seed_from_u64(9);
    random_episodes(&mut agent, 20, &mut rng);
    // KLs are expectations over the states the policy is trained on: probe replay's states.
    let probe: Vec<f32> = agent.replay.transitions().step_by(3).flat_map(|t| t.observation).collect();
    let periods = 6;
    // Per target period, each kind's largest KL over the period, as a multiple of its bound.
    let mut peaks = vec![[0.0f64; 3]; periods];
    let mut first = None;
    let mut last = None;
    for update in 0..periods * period {
        let metrics = agent.update().expect("replay is full enough");
        let measured = agent.agent.kl_from_target(&probe);
        for (kind, bound) in bounds.iter().enumerate() {
            let ratio = measured[kind].iter().fold(0.0f64, |m, &x| m.max(x)) / bound;
            let peak = &mut peaks[update / period][kind];
            *peak = peak.max(ratio);
        }
        first.get_or_insert(metrics.clone());
        last = Some(metrics);
    }
    eprintln!("peak KL / bound per target period [categorical, mean, std]: {peaks:.2?}");
    let (first, last) = (first.unwrap(), last.unwrap());
    // Adam's first steps move every parameter by the full learning rate whatever the penalty,
    // so the first period may overshoot; from then on the multipliers hold every KL near its
    // bound.
    for (period, peak) in peaks.iter().enumerate().skip(1) {
        assert!(peak.iter().all(|&p| p <= 1.5), "target period {period}: peak KL / bound {peak:?}");
    }
    // A bound with slack lowers its multiplier, and the policy moves further each period until
    // its KLs come up to their bounds: nothing stalls it.
    for (name, before, after) in [
        ("categorical", &first.alpha_categorical, &last.alpha_categorical),
        ("mean", &first.alpha_mean, &last.alpha_mean),
    ] {
        assert!(after.iter().zip(before).all(|(a, b)| a < b), "{name} multipliers {before:?} -> {after:?}");
    }
    let late = peaks[periods - 1];
    assert!(late[0] > 0.3 && late[1] > 0.3, "last period's peak KL / bound {late:?}: the policy stalled");
}

#[test]
fn a_reward_range_clips_the_critic_targets_to_the_returns_it_allows() {
    // The right and up rewards of random episodes average about 0.25 a step, so the targets
    // of a fresh critic start near there; a reward range of [0, 0.01] at γ = 0.95 allows
    // returns of at most 0.2.
    let largest_target = |reward_range| {
        let mut agent = Learning::new(LearnerConfig { reward_range, ..small_config() }, 12);
        random_episodes(&mut agent, 20, &mut SmallRng::seed_from_u64(13));
        (0..30).map(|_| agent.update().expect("replay is full enough").mean_target).fold(f64::MIN, f64::max)
    };
    let unclipped = largest_target(None);
    let clipped = largest_target(Some([0.0, 0.01]));
    assert!(unclipped > 0.2, "the unclipped targets reached only {unclipped}: the test shows nothing");
    assert!(clipped <= 0.2 + 1e-6, "a mean target of {clipped} passed the largest return of 0.2");
}

#[test]
fn a_saved_and_loaded_checkpoint_acts_identically() {
    let mut learning = Learning::new(small_config(), 11);
    let mut rng = SmallRng::seed_from_u64(12);
    random_episodes(&mut learning, 12, &mut rng);
    for _ in 0..20 {
        learning.update().unwrap();
    }
    let agent = learning.agent;
    let bytes = agent.to_bytes().unwrap();
    let loaded = Agent::<CpuTrain>::from_bytes(&bytes).unwrap();
    assert_eq!(loaded.updates(), 20);
    let policy_bytes = agent.snapshot().unwrap().to_bytes().unwrap();
    let policy_file = PolicySnapshot::from_bytes(&policy_bytes).unwrap();
    assert_eq!((policy_file.updates, policy_file.tasks(), policy_file.dims()), (20, TASKS, DIMS));
    let a = agent.snapshot().unwrap();
    for b in [loaded.snapshot().unwrap(), policy_file] {
        for i in 0..20 {
            let obs = [(i as f32 / 10.0) - 1.0, 0.5 - (i as f32 / 20.0)];
            for task in 0..TASKS {
                let mean =
                    |s: &PolicySnapshot| s.act(&obs, task, ActMode::Mean, &mut SmallRng::seed_from_u64(0)).unwrap();
                assert_eq!(mean(&a), mean(&b), "mean action differs after loading");
                let sample =
                    |s: &PolicySnapshot| s.act(&obs, task, ActMode::Sample, &mut SmallRng::seed_from_u64(i)).unwrap();
                assert_eq!(sample(&a), sample(&b), "sampled action differs after loading");
            }
        }
    }
    // A damaged or foreign policy file is refused, and neither kind of file passes for the other.
    let refused = |b: &[u8]| PolicySnapshot::from_bytes(b).expect_err("a bad policy file loaded").to_string();
    let mut damaged_policy = policy_bytes.clone();
    damaged_policy[policy_bytes.len() / 2] ^= 0x10;
    assert!(refused(&damaged_policy).contains("checksum"), "{}", refused(&damaged_policy));
    assert!(refused(&bytes).contains("not a policy file"), "{}", refused(&bytes));
    assert!(Agent::<CpuTrain>::from_bytes(&policy_bytes).is_err(), "a policy file loaded as an agent");
    for cut in [0, 7, 8, 11, policy_bytes.len() - 1] {
        assert!(!refused(&policy_bytes[..cut]).is_empty());
    }
    // A damaged checkpoint is refused with a clear error, not loaded or panicked on.
    let mut damaged = bytes.clone();
    let middle = damaged.len() / 2;
    damaged[middle] ^= 0x40;
    let load = |b: &[u8]| Agent::<CpuTrain>::from_bytes(b).err().expect("a bad checkpoint loaded").to_string();
    assert!(load(&damaged).contains("checksum"), "{}", load(&damaged));
    for cut in [0, 5, 8, 12, 100, bytes.len() - 1] {
        assert!(!load(&bytes[..cut]).is_empty());
    }
    // Another version of the format says so.
    let mut newer = bytes.clone();
    newer[7] = b'9';
    assert!(load(&newer).contains("a newer checkpoint format (version 9)"), "{}", load(&newer));
}

/// A checkpoint written before the learner became its own crate (by `Agent::save` of the
/// `offboard::learner` of that time, for a 2-task agent on 3-wide observations and 2-wide
/// actions) still loads and acts.
#[test]
fn a_checkpoint_from_before_the_split_loads() {
    let bytes = include_bytes!("data/agent-v1-before-split.ckpt");
    let agent = Agent::<CpuTrain>::from_bytes(bytes).unwrap();
    assert_eq!((agent.config().tasks, agent.dims()), (2, Dims { observation: 3, action: 2 }));
    let acted = agent.snapshot().unwrap().act(&[0.1, -0.2, 0.3], 1, ActMode::Mean, &mut SmallRng::seed_from_u64(0));
    assert!(acted.unwrap().action.iter().all(|a| a.is_finite()));
    assert_eq!(agent.config().reward_range, None, "version 1 clipped no targets");
    // Written again, it is this build's version and holds what it held: the same bytes as
    // before but for the version digit and what versions 2 and 3 added (no reward range and
    // no taken action in the E-step: one byte each).
    let again = agent.to_bytes().unwrap();
    assert_eq!(again[7], b'0' + learner::checkpoint::VERSION);
    let body = |b: &[u8]| b[8..b.len() - 4].to_vec();
    assert_eq!(body(&again), [body(bytes), vec![0, 0]].concat());
    assert_eq!(Agent::<CpuTrain>::from_bytes(&again).unwrap().to_bytes().unwrap(), again);
}

#[test]
fn bad_input_is_refused_with_an_error() {
    let mut agent = Agent::<CpuTrain>::new(small_config(), DIMS, 1).unwrap();
    assert!(agent.act(&[0.0], 0, ActMode::Mean).is_err(), "wrong observation width");
    assert!(agent.act(&[f32::NAN, 0.0], 0, ActMode::Mean).is_err(), "non-finite observation");
    assert!(agent.act(&[0.0, 0.0], TASKS, ActMode::Mean).is_err(), "no such task");
    let transition = Transition {
        episode: 0,
        observation: vec![0.0, 0.0],
        action: vec![0.0],
        log_behaviour: 0.0,
        rewards: vec![0.0; TASKS],
        terminal: false,
        last: true,
        next_observation: vec![0.0, 0.0],
    };
    assert!(transition.check(DIMS, TASKS).is_err(), "wrong action width");
    let nan = Transition { action: vec![0.0, f32::NAN], ..transition.clone() };
    assert!(nan.check(DIMS, TASKS).is_err(), "non-finite action");
    let good = Transition { action: vec![0.0, 0.0], ..transition };
    good.check(DIMS, TASKS).unwrap();
    let mut replay = Replay::new(10);
    replay.push(good);
    let mut batch = replay.sample(1, 1, &mut SmallRng::seed_from_u64(0)).unwrap();
    batch.rewards.pop();
    assert!(agent.update(&batch).is_err(), "updated on a batch missing a reward");
    assert!(Agent::<CpuTrain>::new(LearnerConfig { action_samples: 0, ..small_config() }, DIMS, 1).is_err());
}
