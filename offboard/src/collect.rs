//! Reloaded data, as the paper trains from it: episodes of the scripted expert with Gaussian
//! noise on its actions, kept as replay transitions that carry the behaviour's true
//! log-probability.
//!
//! Why noise: a deterministic expert has no density, so no learned policy's ratio to it is
//! finite and Retrace cuts every trace through its steps; the value of inserting then moves back
//! one tick per target update. With actions drawn from `N(expert's action, S²)` in the
//! network's box, the ratio `π/μ` is defined everywhere and traces run on where the learned
//! policy agrees with the expert.
//!
//! `peg collect --policy expert --noise S --episodes N --out DIR` writes `DIR/replay.log` (the
//! replay-log format `peg train --reload-replay DIR` reads), `DIR/episodes.jsonl` and
//! `DIR/summary.json`.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Instant;

use learner::replay_log::ReplayLog;
use protocol::link::{Action, EpisodeStart, ObservationMsg, OrientationRequest};
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;

use crate::Error;
use crate::actor::{ActedStep, transitions};
use crate::checkpoint::CELL_DIMS;
use crate::expert::{ExpertConfig, ExpertGeometry, ScriptedExpert};
use crate::features::{FeatureFrame, ObservationStack, from_box, to_box};
use crate::policy::{EpisodeRequest, Policy};
use crate::report::{self, EpisodeRecord, Summary};
use crate::rewards::TASKS;
use crate::rig::{PolicyFactory, RigConfig, run_episodes};

const LOG_SQRT_2PI: f32 = 0.918_938_5;

/// The steps each episode's policy took, by episode id.
pub type StepLog = Arc<Mutex<BTreeMap<u32, Vec<ActedStep>>>>;

/// The scripted expert with Gaussian noise of standard deviation `noise` (in the network's
/// box, where actions span [−1, 1]) on every action, keeping each noisy action and its
/// log-density.
pub struct NoisyExpert {
    expert: ScriptedExpert,
    noise: f32,
    frame: FeatureFrame,
    stack: ObservationStack,
    seed: u64,
    rng: SmallRng,
    steps: StepLog,
    episode: u32,
    task: usize,
}

impl NoisyExpert {
    /// The expert of `config`'s cell with noise `noise` (> 0), its steps into `steps`, recorded
    /// as acting for `task`; `seed` and the episode's id fix each episode's noise.
    pub fn new(config: &RigConfig, noise: f32, seed: u64, steps: StepLog, task: usize) -> Self {
        Self {
            expert: ScriptedExpert::new(ExpertGeometry::of_cell(&config.cell), ExpertConfig::default()),
            noise,
            frame: FeatureFrame::of_rig(config),
            stack: ObservationStack::default(),
            seed,
            rng: SmallRng::seed_from_u64(seed),
            steps,
            episode: 0,
            task,
        }
    }
}

/// A draw from `N(mean, noise²)` per dimension and its log-density.
fn gaussian(mean: &[f32], noise: f32, rng: &mut impl Rng) -> (Vec<f32>, f32) {
    let z: Vec<f32> = mean.iter().map(|_| rng.sample(StandardNormal)).collect();
    let action = mean.iter().zip(&z).map(|(m, z)| m + noise * z).collect();
    let log_prob = z.iter().map(|z| -0.5 * z * z - noise.ln() - LOG_SQRT_2PI).sum();
    (action, log_prob)
}

impl Policy for NoisyExpert {
    fn begin_episode(&mut self, start: &EpisodeStart) {
        self.expert.begin_episode(start);
        self.stack.reset();
        self.episode = start.tag.episode;
        self.rng = SmallRng::seed_from_u64(self.seed ^ (u64::from(self.episode) << 32));
        if let Ok(mut steps) = self.steps.lock() {
            steps.insert(self.episode, Vec::new());
        }
    }

    fn act(&mut self, obs: &ObservationMsg) -> Option<Action> {
        let scripted = self.expert.act(obs)?;
        let observation = self.stack.push(self.frame.features(&obs.observation));
        let (action, log_prob) = gaussian(&to_box(&scripted, self.frame.limits()), self.noise, &mut self.rng);
        let physical = from_box(&action, self.frame.limits());
        if let Ok(mut steps) = self.steps.lock() {
            let step = ActedStep { tick: obs.tag.tick, observation, action, log_prob, task: self.task };
            steps.entry(self.episode).or_default().push(step);
        }
        Some(physical)
    }

    fn reorientations(&self) -> u32 {
        self.expert.reorientations()
    }
}

/// The noisy expert's episodes for `requests`, each handed to `on_episode` with its record and
/// its replay transitions (all seven rewards each, or the shaped reward alone when
/// `shaped_only`), numbered by the requests' episode ids.
pub fn noisy_expert_episodes(
    rig: &RigConfig,
    noise: f32,
    requests: Vec<EpisodeRequest>,
    shaped_only: bool,
    mut on_episode: impl FnMut(&EpisodeRecord, Vec<learner::replay::Transition>) + Send,
) -> Result<(), Error> {
    check_noise(noise)?;
    let steps: StepLog = Arc::default();
    let (shared, config) = (steps.clone(), rig.clone());
    let seed = requests.first().map_or(0, |r| u64::from(r.seed));
    let factory: PolicyFactory =
        Box::new(move || Box::new(NoisyExpert::new(&config, noise, seed, shared.clone(), 0)) as Box<dyn Policy + Send>);
    run_episodes(
        rig,
        factory,
        requests,
        |outcome| {
            let episode = outcome.request.episode;
            let acted = steps.lock().ok().and_then(|mut s| s.remove(&episode)).unwrap_or_default();
            let episode_transitions =
                transitions(&outcome.steps, Some(outcome.end.reason), &acted, u64::from(episode), shaped_only);
            on_episode(&EpisodeRecord::of(outcome), episode_transitions);
        },
        |_, _| {},
    )?;
    Ok(())
}

/// Refuses a noise that is not a positive number (a deterministic expert has no density).
fn check_noise(noise: f32) -> Result<(), Error> {
    if noise.is_finite() && noise > 0.0 {
        Ok(())
    } else {
        Err(Error::Usage(format!("the expert's noise must be a positive number, not {noise}")))
    }
}

/// What `peg collect` does.
#[derive(Debug, Clone)]
pub struct CollectConfig {
    /// The cell and controller.
    pub rig: RigConfig,
    /// Episodes to collect.
    pub episodes: u32,
    /// Seed of the first episode; episode i uses seed + i.
    pub seed: u32,
    /// Initial tip orientation.
    pub orientation: OrientationRequest,
    /// The noise's standard deviation in the network's box.
    pub noise: f32,
    /// Output directory; must not hold a collection already.
    pub out: PathBuf,
}

/// Collects `config.episodes` noisy-expert episodes into `config.out`, calling `progress` after
/// each; returns their summary.
pub fn collect(config: &CollectConfig, mut progress: impl FnMut(&EpisodeRecord) + Send) -> Result<Summary, Error> {
    if config.episodes == 0 {
        return Err(Error::Usage("--episodes must be at least 1".into()));
    }
    check_noise(config.noise)?;
    let log_path = config.out.join("replay.log");
    if log_path.exists() {
        return Err(Error::Usage(format!("{} exists: choose another --out", log_path.display())));
    }
    std::fs::create_dir_all(&config.out).map_err(|e| learner::Error::io(&config.out, e))?;
    let (mut log, _) = ReplayLog::open(&log_path)?;
    let requests = (0..config.episodes)
        .map(|i| EpisodeRequest {
            episode: i + 1,
            seed: config.seed.wrapping_add(i),
            orientation: config.orientation,
            stop_on_success: false,
            record: true,
        })
        .collect();
    let started = Instant::now();
    let mut records = Vec::new();
    let mut failed: Option<Error> = None;
    noisy_expert_episodes(&config.rig, config.noise, requests, false, |record, transitions| {
        // One writer: each transition is checked, then logged; the first failure stops the rest.
        for t in &transitions {
            if failed.is_some() {
                break;
            }
            if let Err(e) = t.check(CELL_DIMS, TASKS).and_then(|()| log.append(t)) {
                failed = Some(e.into());
            }
        }
        progress(record);
        records.push(record.clone());
    })?;
    log.sync()?;
    if let Some(e) = failed {
        return Err(e);
    }
    let summary = Summary::of(&records, started.elapsed().as_secs_f64());
    report::write(&config.out, &records, &summary)?;
    Ok(summary)
}
