//! Training on the cell: actor threads, each with its own cell and controller in lockstep (or a
//! remote cell served by `peg cell`, [`crate::remote`]) and the learned policy streaming actions
//! through the learner link, and the learner on the calling thread, joined by crossbeam
//! channels.
//!
//! The learner stores every transition in replay and in the crash-safe replay log, updates the
//! agent `updates_per_step` times per environment step (an actor waits before its next episode
//! while the learner is more than one episode behind), publishes the policy to the actors,
//! lets the scheduler (SAC-Q, or one fixed task for MPO) pick the next episode's intentions,
//! appends one row per episode to `metrics.csv`, and checkpoints atomically every
//! `checkpoint_every` episodes. `resume` continues a run from its last checkpoint with all of its
//! replay.
//!
//! A run directory holds `agent.ckpt`, `state.json`, `replay.log`, `metrics.csv` (per
//! episode: each task's return, the intentions, success, the flips by drop and by poke) and
//! `updates.csv` (every Nth update's losses, temperatures, KLs, bounds and multipliers:
//! [`crate::updates`]).

use std::fs::OpenOptions;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::thread;
use std::time::Duration;

use crossbeam_channel::{Receiver, Sender, TryRecvError, bounded, unbounded};
use protocol::link::{EndReason, OrientationRequest};
use rand::SeedableRng;
use rand::rngs::SmallRng;
use serde::{Deserialize, Serialize};

use learner::backend::Train;
use learner::rate_limiter::RateLimiter;
use learner::replay::Transition;
use learner::replay_log::{LoggedReplay, ReplayLog};
use learner::scheduler::{Scheduler, SchedulerConfig};
use learner::{ActMode, Agent, LearnerConfig, PolicySnapshot};

use crate::Error;
use crate::actor::{ActedStep, ActorShared, LearnedPolicy, shaped_transition, transitions};
use crate::checkpoint;
use crate::collect::noisy_expert_episodes;
use crate::features::FeatureFrame;
use crate::flips::{FlipKind, flips};
use crate::policy::{EpisodeOutcome, EpisodeRequest, Policy, Step};
use crate::remote::{CellAddress, RemoteCell};
use crate::report::write_atomic;
use crate::rewards::{REWARD_RANGE, TASKS, Task};
use crate::rig::{PolicyFactory, RigConfig, run_episodes};
use crate::secure_link::LinkKey;
use crate::updates::{self, UpdatesCsv};

/// Which agent trains.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Algorithm {
    /// SAC-X with an RHPO policy on the seven tasks.
    SacxRhpo,
    /// Single-task MPO on the shaped reward.
    Mpo,
}

/// Updates between target-network updates in `peg train`. The paper's 500 (SAC-X + RHPO) and
/// 200 (MPO) are for a learner that ran far more updates than one machine does in hours: the
/// M-step's KLs are measured against the target, so the policy moves about one trust region
/// per target period, and value propagates a few ticks per period. At 25, a run of 20,000
/// updates has 800 target periods. A deviation from the paper, made for the update budget
/// (`docs/learning/`: in 4,000 updates from reloaded data the policy's standard deviations fell
/// from 0.50 to 0.32 with 25, and to 0.48 with 100).
pub const TARGET_PERIOD: u64 = 25;

/// Bound on the standard deviations' KL per action dimension, ε_Σ, in `peg train`: the paper's is
/// 1e-5. With a target period of 25 the M-step moved the standard deviations with KLs of up to
/// 1e-4 an update, and the paper's bound would hold them back again. A deviation from the paper,
/// made with [`TARGET_PERIOD`].
pub const EPSILON_STD: f64 = 5e-4;

/// Starting multiplier on the standard deviations' KL in `peg train`: MPO's reference
/// implementation starts at 1,000. Adam moves it about 0.01 an update, so from 1,000 it can
/// fall by only about 200 in a run of 20,000 updates, whatever the KL; from 100 it can reach
/// wherever the KL puts it within the run.
pub const INITIAL_ALPHA_STD: f64 = 100.0;

impl Algorithm {
    /// The learner's default configuration for this algorithm: the paper's, except for the
    /// target period and the standard deviations' bound and multiplier ([`TARGET_PERIOD`],
    /// [`EPSILON_STD`], [`INITIAL_ALPHA_STD`]), and with the critic's targets clipped to the
    /// returns the cell's rewards allow ([`REWARD_RANGE`]).
    pub fn learner(self) -> LearnerConfig {
        let paper = match self {
            Self::SacxRhpo => LearnerConfig::sacx(TASKS),
            Self::Mpo => LearnerConfig::mpo(),
        };
        LearnerConfig {
            target_period: TARGET_PERIOD,
            epsilon_std: EPSILON_STD,
            initial_alpha_std: INITIAL_ALPHA_STD,
            reward_range: Some(REWARD_RANGE),
            ..paper
        }
    }

    /// The main task's index among the learner's tasks.
    fn main_task(self) -> usize {
        match self {
            Self::SacxRhpo => Task::Insert.index(),
            Self::Mpo => 0,
        }
    }
}

/// How a training run is set up.
#[derive(Debug, Clone)]
pub struct TrainConfig {
    /// Which agent.
    pub algorithm: Algorithm,
    /// The learner's configuration.
    pub learner: LearnerConfig,
    /// Local actor threads, each with its own cell and controller.
    pub actors: usize,
    /// Episodes in the whole run (a resumed run counts those done before).
    pub episodes: u32,
    /// Run directory.
    pub out: PathBuf,
    /// Continue the run in `out` from its last checkpoint.
    pub resume: bool,
    /// Seed of the run; episode `i` resets the cell with `seed + i`.
    pub seed: u32,
    /// The tip's orientation at each episode's reset.
    pub orientation: OrientationRequest,
    /// Learner updates per environment step.
    pub updates_per_step: f64,
    /// The share of each batch's segments drawn to end on a terminal step (a wrench stop) from
    /// those in replay; 0, the paper's uniform replay, by default. A deviation from the paper
    /// for a critic that sees stops too seldom to learn that nothing lies beyond them
    /// (`docs/learning/critic-values/`).
    pub terminal_share: f64,
    /// Episodes between checkpoints.
    pub checkpoint_every: u32,
    /// Updates between rows of `updates.csv`.
    pub update_metrics_every: u64,
    /// Intentions per episode (SAC-X's segments).
    pub segments: usize,
    /// Scripted-expert episodes put into replay before learning starts.
    pub seed_expert_episodes: u32,
    /// Standard deviation of the seeding expert's Gaussian noise, in the network's action box.
    pub expert_noise: f32,
    /// Run directories whose replays a fresh agent starts from, in this order ("reloaded data");
    /// for MPO, each transition's seven rewards become the shaped reward.
    pub reload_replay: Vec<PathBuf>,
    /// Cells served by `peg cell`, each driven by an actor of its own beside the local ones.
    pub cells: Vec<CellAddress>,
    /// How long an actor waits for its lost remote cell to come back before the run stops.
    pub reconnect_for: Duration,
    /// The remote cells' pre-shared key ([`crate::secure_link`]); needed off this machine.
    pub key: Option<LinkKey>,
    /// The cell, controller and link.
    pub rig: RigConfig,
}

impl TrainConfig {
    /// Defaults that run: one actor, checkpoints every 10 episodes, three intentions.
    pub fn new(algorithm: Algorithm, episodes: u32, out: PathBuf) -> Self {
        Self {
            algorithm,
            learner: algorithm.learner(),
            actors: 1,
            episodes,
            out,
            resume: false,
            seed: 1,
            orientation: OrientationRequest::Random,
            updates_per_step: 0.05,
            terminal_share: 0.0,
            checkpoint_every: 10,
            update_metrics_every: 10,
            segments: 3,
            seed_expert_episodes: 0,
            expert_noise: 0.02,
            reload_replay: Vec::new(),
            cells: Vec::new(),
            reconnect_for: Duration::from_secs(60),
            key: None,
            rig: RigConfig::default(),
        }
    }
}

/// Progress kept beside the checkpoint.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct RunState {
    algorithm: Algorithm,
    /// Resumes so far: replay's episode ids carry it, so that a rerun episode never joins the
    /// part of it logged before a crash.
    #[serde(default)]
    generation: u32,
    episodes_done: u32,
    env_steps: u64,
    scheduler: Scheduler,
}

/// One row of `metrics.csv`.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeMetrics {
    /// Episode number within the run (1-based).
    pub episode: u32,
    /// The actor that ran it.
    pub actor: usize,
    /// The intentions that acted, in order.
    pub intentions: Vec<usize>,
    /// Each of the seven tasks' undiscounted return.
    pub returns: [f64; TASKS],
    /// Insert held for 20 ticks.
    pub success: bool,
    /// Peg flips by drop and by poke ([`crate::flips`]).
    pub flips: [usize; 2],
    /// Learner updates so far.
    pub updates: u64,
    /// Transitions in replay.
    pub replay: usize,
}

const METRICS_HEADER: &str =
    "episode,actor,intentions,success,reach,open,grasp,lift,push,align,insert,drops,pokes,updates,replay";

impl EpisodeMetrics {
    fn csv(&self) -> String {
        let intentions: Vec<String> = self.intentions.iter().map(|t| Task::ALL[*t].name().to_string()).collect();
        let returns: Vec<String> = self.returns.iter().map(|r| format!("{r:.3}")).collect();
        format!(
            "{},{},{},{},{},{},{},{},{}",
            self.episode,
            self.actor,
            intentions.join("+"),
            u8::from(self.success),
            returns.join(","),
            self.flips[0],
            self.flips[1],
            self.updates,
            self.replay
        )
    }
}

/// What an actor sends the learner after each episode.
struct EpisodeReport {
    actor: usize,
    transitions: Vec<Transition>,
    intentions: Vec<usize>,
    segment_main_returns: Vec<f64>,
    returns: [f64; TASKS],
    success: bool,
    flips: [usize; 2],
}

/// Where an actor runs its episodes. (One per actor thread, made once: its size does not matter.)
#[allow(clippy::large_enum_variant)]
enum ActorCell {
    /// A cell and controller of its own, in this process.
    Local(RigConfig),
    /// A cell served by `peg cell` ([`crate::remote`]).
    Remote(RemoteCell),
}

/// What an actor saw of one episode.
struct Seen {
    /// Every step.
    steps: Vec<Step>,
    /// How it ended: `None` for an episode whose cell was lost part way.
    end: Option<EndReason>,
    /// Insert held for 20 ticks.
    success: bool,
}

impl ActorCell {
    /// Runs `request` with `policy`. A remote cell lost part way ends the episode where it
    /// stopped (logged); one that stays away past its reconnection time is an error.
    fn run(&mut self, policy: LearnedPolicy, request: EpisodeRequest) -> Result<Seen, Error> {
        let seen = |o: &EpisodeOutcome| Seen {
            steps: o.steps.clone(),
            end: Some(o.end.reason),
            success: o.success.succeeded(),
        };
        match self {
            Self::Local(rig) => {
                let mut got = None;
                let factory: PolicyFactory = Box::new(move || Box::new(policy) as Box<dyn Policy + Send>);
                run_episodes(rig, factory, vec![request], |o| got = Some(seen(o)), |_, _| {})?;
                got.ok_or_else(|| Error::Link(format!("episode {} ended without an outcome", request.episode)))
            }
            Self::Remote(cell) => {
                let mut policy = policy;
                match cell.run_episode(&mut policy, &request) {
                    Ok(outcome) => Ok(seen(&outcome)),
                    Err(Error::Interrupted(cut)) => {
                        let cut = *cut;
                        eprintln!(
                            "peg: cell {}: episode {} cut short after {} observations ({}); it is kept as far \
                             as it went",
                            cell.address(),
                            request.episode,
                            cut.steps.len(),
                            cut.cause
                        );
                        Ok(Seen { steps: cut.steps, end: None, success: cut.success.succeeded() })
                    }
                    Err(e) => Err(e),
                }
            }
        }
    }
}

/// The local actors, then one per remote cell.
fn actor_cells(config: &TrainConfig) -> Vec<ActorCell> {
    let local = (0..config.actors).map(|_| ActorCell::Local(config.rig.clone()));
    let remote = config.cells.iter().map(|address| {
        ActorCell::Remote(RemoteCell::new(address.clone(), &config.rig, config.key.clone(), config.reconnect_for))
    });
    local.chain(remote).collect()
}

/// What an episode report needs besides the episode.
#[derive(Debug, Clone, Copy)]
struct ReportShape {
    segments: usize,
    ticks: u32,
    main: usize,
    shaped_only: bool,
    /// The resume generation, in the high half of replay's episode ids.
    generation: u64,
}

impl ReportShape {
    /// The learner's view of an episode `actor` ran: its transitions, returns, intentions and
    /// flips.
    fn report(&self, actor: usize, request: &EpisodeRequest, seen: &Seen, acted: &[ActedStep]) -> EpisodeReport {
        let episode = self.generation | u64::from(request.episode);
        let transitions = transitions(&seen.steps, seen.end, acted, episode, self.shaped_only);
        let (returns, intentions, segment_main_returns) =
            summarise(&transitions, acted, &seen.steps, self.segments, self.ticks, self.main);
        // MPO has no intentions: its one task is the shaped reward.
        let intentions = if self.shaped_only { Vec::new() } else { intentions };
        let found = flips(&seen.steps);
        let count = |kind: FlipKind| found.iter().filter(|f| f.kind == kind).count();
        EpisodeReport {
            actor,
            transitions,
            intentions,
            segment_main_returns,
            returns,
            success: seen.success,
            flips: [count(FlipKind::Drop), count(FlipKind::Poke)],
        }
    }
}

/// What a finished run did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TrainSummary {
    /// Episodes done in the run, including those before a resume.
    pub episodes: u32,
    /// Learner updates.
    pub updates: u64,
    /// Transitions in replay.
    pub replay: usize,
}

fn run_paths(out: &Path) -> (PathBuf, PathBuf, PathBuf, PathBuf) {
    (out.join("agent.ckpt"), out.join("state.json"), out.join("replay.log"), out.join("metrics.csv"))
}

fn io_format(path: &Path, e: impl std::fmt::Display) -> Error {
    Error::Format { path: path.display().to_string(), message: e.to_string() }
}

/// Per-task returns, the intention sequence and the main task's return per segment.
fn summarise(
    transitions: &[Transition],
    acted: &[ActedStep],
    steps: &[Step],
    segments: usize,
    ticks: u32,
    main: usize,
) -> ([f64; TASKS], Vec<usize>, Vec<f64>) {
    let mut returns = [0.0; TASKS];
    for s in steps.iter().skip(1) {
        for (total, r) in returns.iter_mut().zip(s.rewards) {
            *total += r;
        }
    }
    let segment_of = |tick: u32| ((tick as usize * segments) / ticks.max(1) as usize).min(segments.max(1) - 1);
    let mut intentions = vec![None; segments.max(1)];
    for step in acted {
        intentions[segment_of(step.tick)].get_or_insert(step.task);
    }
    let mut segment_returns = vec![0.0; segments.max(1)];
    for (t, step) in transitions.iter().zip(acted) {
        segment_returns[segment_of(step.tick)] += f64::from(t.rewards.get(main).copied().unwrap_or(0.0));
    }
    // Segments nobody acted in (an episode cut short) end the sequence.
    let intentions: Vec<usize> = intentions.into_iter().map_while(|t| t).collect();
    (returns, intentions, segment_returns)
}

/// The next episode's intentions.
fn plan(algorithm: Algorithm, scheduler: &Scheduler, segments: usize, rng: &mut SmallRng) -> Vec<usize> {
    match algorithm {
        Algorithm::Mpo => vec![0],
        Algorithm::SacxRhpo => {
            let mut sequence = Vec::with_capacity(segments);
            for _ in 0..segments {
                sequence.push(scheduler.choose(&sequence, rng));
            }
            sequence
        }
    }
}

/// Trains as `config` says, calling `progress` after every episode.
pub fn train(config: &TrainConfig, mut progress: impl FnMut(&EpisodeMetrics)) -> Result<TrainSummary, Error> {
    if config.episodes == 0 || config.checkpoint_every == 0 || config.segments == 0 {
        return Err(Error::Usage("episodes, checkpoint-every and segments must be at least 1".into()));
    }
    if config.actors + config.cells.len() == 0 {
        return Err(Error::Usage("no actor: give at least one local actor or one remote cell".into()));
    }
    if !(config.updates_per_step.is_finite() && config.updates_per_step >= 0.0) {
        return Err(Error::Usage("updates per step must be a finite number ≥ 0".into()));
    }
    if !(0.0..=1.0).contains(&config.terminal_share) {
        return Err(Error::Usage(format!("the terminal share must lie in [0, 1], not {}", config.terminal_share)));
    }
    // A segment never spans two episodes, so one longer than an episode is never drawn and the
    // learner would wait for a batch for ever.
    let ticks = config.rig.controller.episode_ticks;
    if !(1..=ticks as usize).contains(&config.learner.segment_length) {
        return Err(Error::Usage(format!(
            "a replay segment must be 1 to {ticks} steps (an episode's ticks), not {}",
            config.learner.segment_length
        )));
    }
    let tasks = match config.algorithm {
        Algorithm::SacxRhpo => TASKS,
        Algorithm::Mpo => 1,
    };
    if config.learner.tasks != tasks {
        return Err(Error::Usage(format!(
            "this algorithm learns {tasks} task(s), the learner is set up for {}",
            config.learner.tasks
        )));
    }
    let (agent_path, state_path, log_path, metrics_path) = run_paths(&config.out);
    if config.resume && !state_path.is_file() {
        return Err(Error::Usage(format!(
            "no run to resume: {} is not a file (start a run without --resume)",
            state_path.display()
        )));
    }
    std::fs::create_dir_all(&config.out).map_err(|e| Error::file(&config.out, e))?;
    let dims = checkpoint::CELL_DIMS;
    let shaped_only = config.algorithm == Algorithm::Mpo;
    let main = config.algorithm.main_task();

    // The agent, its progress and its replay: fresh, or from the run's last checkpoint.
    let (mut agent, mut state) = if config.resume {
        let text = std::fs::read_to_string(&state_path).map_err(|e| Error::file(&state_path, e))?;
        let state: RunState = serde_json::from_str(&text).map_err(|e| io_format(&state_path, e))?;
        if state.algorithm != config.algorithm {
            return Err(Error::Usage(format!("{} was trained with {:?}", config.out.display(), state.algorithm)));
        }
        let state = RunState { generation: state.generation + 1, ..state };
        (checkpoint::load(&agent_path)?, state)
    } else {
        if state_path.exists() {
            return Err(Error::Usage(format!(
                "{} holds a run already: --resume it or choose another --out",
                config.out.display()
            )));
        }
        let scheduler = Scheduler::new(SchedulerConfig { segments: config.segments, ..SchedulerConfig::sac_q(tasks) });
        let state = RunState { algorithm: config.algorithm, generation: 0, episodes_done: 0, env_steps: 0, scheduler };
        (Agent::new(config.learner.clone(), dims, u64::from(config.seed))?, state)
    };
    // An episode the log holds only part of (killed while it was written) ends where it stops;
    // it is run again whole, under a new generation of episode ids.
    let learner = agent.config();
    let (mut replay, _) = LoggedReplay::open(&log_path, learner.replay_capacity, dims, learner.tasks)?;
    // Every data set is read before any goes in, so that a bad one leaves the new run's log empty.
    let reloaded = config.reload_replay.iter().filter(|_| !config.resume).map(|dir| ReplayLog::read(&run_paths(dir).2));
    for log in reloaded.collect::<Result<Vec<_>, _>>()? {
        for t in log.transitions {
            replay.insert(if shaped_only { shaped_transition(t) } else { t })?;
        }
    }
    // Metrics rows past the checkpoint belong to episodes that will be run again.
    let rows = std::fs::read_to_string(&metrics_path).unwrap_or_default();
    let kept: Vec<&str> = rows.lines().skip(1).take(state.episodes_done as usize).collect();
    write_atomic(
        &metrics_path,
        format!("{METRICS_HEADER}\n{}", kept.iter().map(|r| format!("{r}\n")).collect::<String>()).as_bytes(),
    )?;
    let mut metrics = OpenOptions::new().append(true).open(&metrics_path).map_err(|e| Error::file(&metrics_path, e))?;
    let task_names: Vec<&str> = match config.algorithm {
        Algorithm::SacxRhpo => Task::ALL.iter().map(|t| t.name()).collect(),
        Algorithm::Mpo => vec!["shaped"],
    };
    let mut updates_csv = UpdatesCsv::open(
        &config.out,
        &updates::header(&task_names, dims.action),
        config.update_metrics_every,
        agent.updates(),
    )?;

    let mut rng = SmallRng::seed_from_u64(u64::from(config.seed) ^ u64::from(state.episodes_done) << 32);
    let episode_base = state.episodes_done;
    if state.episodes_done == 0 && !config.resume {
        seed_with_expert(config, &mut replay, shaped_only)?;
    }

    // Actors: episode ids are spread round-robin; each actor has its own cell and controller.
    let remaining = config.episodes.saturating_sub(state.episodes_done);
    let (report_tx, report_rx) = unbounded::<Result<EpisodeReport, Error>>();
    let mut planners = Vec::new();
    let mut handles = Vec::new();
    let shape = ReportShape {
        segments: config.segments,
        ticks,
        main,
        shaped_only,
        generation: u64::from(state.generation) << 32,
    };
    let cells = actor_cells(config);
    let actors = cells.len();
    for (actor, mut cell) in cells.into_iter().enumerate().take(remaining.max(1) as usize) {
        // Room for one plan: the learner sends the next only once the actor has taken this one.
        let (plan_tx, plan_rx) = bounded::<EpisodePlan>(1);
        let first = EpisodePlan {
            snapshot: agent.snapshot()?,
            intentions: plan(config.algorithm, &state.scheduler, config.segments, &mut rng),
        };
        let slot = Arc::new(Mutex::new(ActorShared {
            snapshot: first.snapshot.clone(),
            plans: Default::default(),
            steps: Default::default(),
        }));
        let _ = plan_tx.send(first);
        planners.push(plan_tx);
        let requests: Vec<EpisodeRequest> = (episode_base..config.episodes)
            .filter(|e| (e - episode_base) as usize % actors == actor)
            .map(|e| EpisodeRequest {
                episode: e + 1,
                seed: config.seed.wrapping_add(e),
                orientation: config.orientation,
                stop_on_success: false,
                record: true,
            })
            .collect();
        let frame = FeatureFrame::of_rig(&config.rig);
        let tx = report_tx.clone();
        let seed = u64::from(config.seed) * 1000 + actor as u64 + u64::from(episode_base) * 7919;
        handles.push(thread::spawn(move || {
            // One episode at a time, each started only once the learner has planned it: the
            // learner holds an actor back while its updates lag behind the ratio, and stops it
            // by hanging up.
            for request in requests {
                let Ok(next) = plan_rx.recv() else { return };
                if let Ok(mut s) = slot.lock() {
                    s.snapshot = next.snapshot;
                    s.plans.push_back(next.intentions);
                }
                let policy = LearnedPolicy::new(
                    slot.clone(),
                    ticks,
                    ActMode::Sample,
                    frame.clone(),
                    seed ^ u64::from(request.episode),
                );
                let seen = match cell.run(policy, request) {
                    Ok(seen) => seen,
                    Err(e) => {
                        let _ = tx.send(Err(e));
                        return;
                    }
                };
                let acted = slot.lock().ok().and_then(|mut s| s.steps.remove(&request.episode)).unwrap_or_default();
                let _ = tx.send(Ok(shape.report(actor, &request, &seen, &acted)));
            }
        }));
    }
    drop(report_tx);

    let mut files = RunFiles { replay: &mut replay, metrics: &mut metrics, updates: &mut updates_csv };
    let result = learn(config, &mut agent, &mut state, &mut files, &report_rx, &planners, &mut rng, &mut progress);
    // Actors finish the episode they are in, and start no other.
    drop(planners);
    drop(report_rx);
    for handle in handles {
        let _ = handle.join();
    }
    result?;
    save_run(&agent, &state, &replay, &config.out)?;
    Ok(TrainSummary { episodes: state.episodes_done, updates: agent.updates(), replay: replay.replay().len() })
}

/// What the learner writes as it goes.
struct RunFiles<'a> {
    replay: &'a mut LoggedReplay,
    metrics: &'a mut std::fs::File,
    updates: &'a mut UpdatesCsv,
}

/// What an actor needs to start its next episode.
struct EpisodePlan {
    /// The policy to act with.
    snapshot: PolicySnapshot,
    /// The intentions of its segments.
    intentions: Vec<usize>,
}

/// The learner's loop: take episodes as they come and update between them, as the rate limiter
/// allows; an actor gets its next episode's plan only while the learner is within one episode
/// of the update ratio.
#[allow(clippy::too_many_arguments)]
fn learn(
    config: &TrainConfig,
    agent: &mut Agent<Train>,
    state: &mut RunState,
    files: &mut RunFiles,
    reports: &Receiver<Result<EpisodeReport, Error>>,
    planners: &[Sender<EpisodePlan>],
    rng: &mut SmallRng,
    progress: &mut impl FnMut(&EpisodeMetrics),
) -> Result<(), Error> {
    let slack = config.updates_per_step * f64::from(config.rig.controller.episode_ticks);
    let limiter = RateLimiter::new(config.updates_per_step, agent.config().min_replay, slack)?;
    // Whether replay had a segment to sample last time: if not, only new episodes can help.
    let mut replay_sampleable = true;
    let mut waiting: Vec<usize> = Vec::new();
    while state.episodes_done < config.episodes {
        let (inserted, updates, size) = (state.env_steps, agent.updates(), files.replay.replay().len());
        if !replay_sampleable || limiter.can_insert(inserted, updates, size) {
            for actor in waiting.drain(..) {
                let next = EpisodePlan {
                    snapshot: agent.snapshot()?,
                    intentions: plan(config.algorithm, &state.scheduler, config.segments, rng),
                };
                // An actor that has gone (its requests done, or failed) needs no plan.
                if let Some(planner) = planners.get(actor) {
                    let _ = planner.send(next);
                }
            }
        }
        let report = if replay_sampleable && limiter.can_update(inserted, updates, size) {
            match reports.try_recv() {
                Ok(report) => Some(report),
                Err(TryRecvError::Empty) => None,
                Err(TryRecvError::Disconnected) => break,
            }
        } else {
            match reports.recv() {
                Ok(report) => Some(report),
                Err(_) => break,
            }
        };
        let Some(report) = report else {
            let c = agent.config();
            let terminal = (c.batch_segments as f64 * config.terminal_share).round() as usize;
            let batch = files.replay.replay().sample_with_terminals(c.batch_segments, terminal, c.segment_length, rng);
            replay_sampleable = batch.is_some();
            if let Some(batch) = batch {
                let measured = agent.update(&batch)?;
                files.updates.record(&measured, agent.config())?;
            }
            continue;
        };
        let report = report?;
        replay_sampleable = true;
        state.env_steps += report.transitions.len() as u64;
        for t in report.transitions {
            files.replay.insert(t)?;
        }
        state.scheduler.update(&report.intentions, &report.segment_main_returns);
        state.episodes_done += 1;
        waiting.push(report.actor);
        let row = EpisodeMetrics {
            episode: state.episodes_done,
            actor: report.actor,
            intentions: report.intentions,
            returns: report.returns,
            success: report.success,
            flips: report.flips,
            updates: agent.updates(),
            replay: files.replay.replay().len(),
        };
        writeln!(files.metrics, "{}", row.csv()).map_err(|e| Error::file(&config.out.join("metrics.csv"), e))?;
        progress(&row);
        if state.episodes_done.is_multiple_of(config.checkpoint_every) {
            save_run(agent, state, files.replay, &config.out)?;
        }
    }
    Ok(())
}

/// Noisy scripted-expert episodes ([`crate::collect`]) into replay (and the log) before
/// learning.
fn seed_with_expert(config: &TrainConfig, replay: &mut LoggedReplay, shaped_only: bool) -> Result<(), Error> {
    if config.seed_expert_episodes == 0 {
        return Ok(());
    }
    // Expert episodes are numbered above any learning episode, so the two never share an id.
    let requests = (0..config.seed_expert_episodes)
        .map(|i| EpisodeRequest {
            episode: u32::MAX - i,
            seed: config.seed.wrapping_add(1_000_000 + i),
            orientation: OrientationRequest::Random,
            stop_on_success: false,
            record: true,
        })
        .collect();
    let mut collected = Vec::new();
    noisy_expert_episodes(&config.rig, config.expert_noise, requests, shaped_only, |_, transitions| {
        collected.extend(transitions);
    })?;
    for t in collected {
        replay.insert(t)?;
    }
    Ok(())
}

/// Agent and progress written atomically, the replay log synced.
fn save_run(agent: &Agent<Train>, state: &RunState, replay: &LoggedReplay, out: &Path) -> Result<(), Error> {
    let (agent_path, state_path, _, _) = run_paths(out);
    replay.sync()?;
    checkpoint::save(agent, &agent_path)?;
    let json = serde_json::to_string_pretty(state)?;
    write_atomic(&state_path, json.as_bytes())
}
