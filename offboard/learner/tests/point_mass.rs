//! The learner end to end on a task small enough to learn in a test: a point mass in the square
//! [−1, 1]², moved by velocity commands, that must reach the corner region x > 0.6, y > 0.6
//! (a sparse main reward) with the help of two dense auxiliary intentions, "go right" and
//! "go up". Reaching it from the start takes at least 10 full-speed steps of the 40; a random walk's
//! spread over 40 steps is about 0.36 per axis, so a random policy almost never gets there.

use offboard::learner::agent::{ActMode, Agent, Dims, LearnerConfig};
use offboard::learner::nets::{CriticNetConfig, PolicyNetConfig};
use offboard::learner::replay::Transition;
use offboard::learner::scheduler::{Scheduler, SchedulerConfig};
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
        ..LearnerConfig::default()
    }
}

/// Random-policy episodes, to fill a replay.
fn random_episodes(agent: &mut Agent, episodes: u64, rng: &mut SmallRng) {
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
            agent.observe(transition).unwrap();
            p = next;
        }
    }
}

/// Runs one episode with the agent acting (sampled) under the scheduler's intentions, storing
/// every transition and updating once per step; the scheduler learns from the main task's
/// return in each segment.
fn train_episode(agent: &mut Agent, scheduler: &mut Scheduler, episode: u64, rng: &mut SmallRng) {
    let mut p = start(rng);
    let mut sequence = Vec::new();
    let mut segment_returns = vec![0.0; SEGMENTS];
    for t in 0..STEPS {
        let segment = t * SEGMENTS / STEPS;
        if sequence.len() == segment {
            sequence.push(scheduler.choose(&sequence, rng));
        }
        let acted = agent.act(&p, sequence[segment], ActMode::Sample).unwrap();
        let next = step(p, &acted.action);
        let r = rewards(next);
        segment_returns[segment] += r[GOAL] as f64;
        agent
            .observe(Transition {
                episode,
                observation: p.to_vec(),
                action: acted.action,
                log_behaviour: acted.log_prob,
                rewards: r,
                terminal: false,
                last: t + 1 == STEPS,
                next_observation: next.to_vec(),
            })
            .unwrap();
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
    let mut agent = Agent::new(small_config(), DIMS, 3).unwrap();
    let mut scheduler =
        Scheduler::new(SchedulerConfig { tasks: TASKS, segments: SEGMENTS, ..SchedulerConfig::default() });
    let mut rng = SmallRng::seed_from_u64(4);
    let mut random_rng = SmallRng::seed_from_u64(5);
    let random = successes(20, |_| vec![random_rng.random_range(-1.0..1.0), random_rng.random_range(-1.0..1.0)]);
    let mut learned = 0;
    let t0 = std::time::Instant::now();
    for episode in 0..150 {
        train_episode(&mut agent, &mut scheduler, episode, &mut rng);
        if episode % 10 == 9 {
            let snapshot = agent.snapshot();
            let mut unused = SmallRng::seed_from_u64(0);
            learned = successes(20, |p| snapshot.act(&p, GOAL, ActMode::Mean, &mut unused).unwrap().action);
            eprintln!(
                "episode {}: {learned}/20 reach the goal, {} updates, {:?}",
                episode + 1,
                agent.updates(),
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

#[test]
fn m_step_updates_keep_the_kls_within_one_and_a_half_times_their_bounds() {
    // The paper's learning rate and bounds, on random-policy data with dense rewards.
    let config = LearnerConfig { learning_rate: 3e-4, ..small_config() };
    let bounds = [config.epsilon_categorical, config.epsilon_mean, config.epsilon_std];
    let mut agent = Agent::new(config, DIMS, 8).unwrap();
    let mut rng = SmallRng::seed_from_u64(9);
    random_episodes(&mut agent, 20, &mut rng);
    // KLs are expectations over the states the policy is trained on: probe replay's states.
    let probe: Vec<f32> = agent.replay().transitions().step_by(3).flat_map(|t| t.observation).collect();
    let mut peak = [0.0f64; 3];
    for update in 0..500 {
        agent.update().expect("replay is full enough");
        let measured = agent.kl_from_target(&probe);
        for (i, name) in ["categorical", "mean", "std"].iter().enumerate() {
            let ratio = measured[i].iter().fold(0.0f64, |m, &x| m.max(x)) / bounds[i];
            assert!(ratio <= 1.5, "update {update}: {name} KL {:?} is {ratio:.2} × its bound", measured[i]);
            peak[i] = peak[i].max(ratio);
        }
    }
    eprintln!("peak KL / bound: categorical {:.2}, mean {:.2}, std {:.2}", peak[0], peak[1], peak[2]);
    // The bounds were active, not idle: the policy did move up to them.
    assert!(peak.iter().all(|&p| p > 0.3), "peak KL / bound {peak:?}");
}

#[test]
fn a_saved_and_loaded_checkpoint_acts_identically() {
    let mut agent = Agent::new(small_config(), DIMS, 11).unwrap();
    let mut rng = SmallRng::seed_from_u64(12);
    random_episodes(&mut agent, 12, &mut rng);
    for _ in 0..20 {
        agent.update().unwrap();
    }
    let dir = std::env::temp_dir().join(format!("peg-checkpoint-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("agent.ckpt");
    agent.save(&path).unwrap();
    let loaded = Agent::load(&path).unwrap();
    assert_eq!(loaded.updates(), 20);
    let (a, b) = (agent.snapshot(), loaded.snapshot());
    for i in 0..20 {
        let obs = [(i as f32 / 10.0) - 1.0, 0.5 - (i as f32 / 20.0)];
        for task in 0..TASKS {
            let mean = |s: &offboard::learner::agent::PolicySnapshot| {
                s.act(&obs, task, ActMode::Mean, &mut SmallRng::seed_from_u64(0)).unwrap()
            };
            assert_eq!(mean(&a), mean(&b), "mean action differs after loading");
            let sample = |s: &offboard::learner::agent::PolicySnapshot| {
                s.act(&obs, task, ActMode::Sample, &mut SmallRng::seed_from_u64(i)).unwrap()
            };
            assert_eq!(sample(&a), sample(&b), "sampled action differs after loading");
        }
    }
    // A damaged checkpoint is refused with a clear error, not loaded or panicked on.
    let mut bytes = std::fs::read(&path).unwrap();
    let middle = bytes.len() / 2;
    bytes[middle] ^= 0x40;
    std::fs::write(&path, &bytes).unwrap();
    let err = Agent::load(&path).err().expect("a damaged checkpoint loaded");
    assert!(err.to_string().contains("checksum"), "{err}");
    std::fs::write(&path, &bytes[..100]).unwrap();
    assert!(Agent::load(&path).is_err());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn bad_input_is_refused_with_an_error() {
    let mut agent = Agent::new(small_config(), DIMS, 1).unwrap();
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
    assert!(agent.observe(transition).is_err(), "wrong action width");
    assert!(agent.update().is_none(), "updated on an empty replay");
    assert!(Agent::new(LearnerConfig { action_samples: 0, ..small_config() }, DIMS, 1).is_err());
}
