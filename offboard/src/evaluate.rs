//! Evaluating a trained agent as the paper does: the policy's mean, on the main task, for whole
//! episodes; the same report as `peg run` plus the flips seen, by drop and by poke.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use learner::ActMode;
use protocol::link::OrientationRequest;
use serde::Serialize;

use crate::Error;
use crate::actor::{ActorShared, LearnedPolicy};
use crate::checkpoint;
use crate::features::FeatureFrame;
use crate::flips::{Flip, FlipKind, flips};
use crate::policy::{EpisodeRequest, Policy};
use crate::report::{self, EpisodeRecord, Summary, write_atomic};
use crate::rewards::Task;
use crate::rig::{PolicyFactory, RigConfig, run_episodes};
use crate::viewer::RerunWriter;

/// What to evaluate, and how.
#[derive(Debug, Clone)]
pub struct EvalConfig {
    /// The agent checkpoint, or a policy file exported from one.
    pub checkpoint: PathBuf,
    /// Episodes.
    pub episodes: u32,
    /// Requested initial tip orientation.
    pub orientation: OrientationRequest,
    /// Seed of the first episode; episode `i` uses `seed + i`.
    pub seed: u32,
    /// Output directory: `episodes.jsonl`, `summary.json`, `flips.json`.
    pub out: PathBuf,
    /// The cell, controller and link.
    pub rig: RigConfig,
    /// Also record every episode for the Rerun viewer into this file.
    pub rerun: Option<PathBuf>,
}

/// The flips of one episode.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EpisodeFlips {
    /// Episode number.
    pub episode: u32,
    /// Every flip, in order.
    pub flips: Vec<Flip>,
}

/// Flips over the whole evaluation.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FlipReport {
    /// Flips by drop.
    pub drops: usize,
    /// Flips by poke.
    pub pokes: usize,
    /// Per episode.
    pub episodes: Vec<EpisodeFlips>,
}

/// What an evaluation found.
#[derive(Debug, Clone)]
pub struct Evaluation {
    /// One record per episode, as `peg run` writes them.
    pub records: Vec<EpisodeRecord>,
    /// Their summary.
    pub summary: Summary,
    /// The flips seen.
    pub flips: FlipReport,
}

/// Runs the evaluation, calling `on_episode` after each episode, and writes its files (and the
/// Rerun recording, when asked for).
pub fn evaluate(config: &EvalConfig, mut on_episode: impl FnMut(&EpisodeRecord) + Send) -> Result<Evaluation, Error> {
    if config.episodes == 0 {
        return Err(Error::Usage("--episodes must be at least 1".into()));
    }
    let policy = checkpoint::load_policy(&config.checkpoint)?;
    // SAC-X acts with its main intention throughout; MPO has only its one task.
    let main = if policy.tasks() > Task::Insert.index() { Task::Insert.index() } else { 0 };
    let shared = Arc::new(Mutex::new(ActorShared {
        snapshot: policy,
        plans: VecDeque::from([vec![main]]),
        steps: Default::default(),
    }));
    let ticks = config.rig.controller.episode_ticks;
    let frame = FeatureFrame::of_rig(&config.rig);
    let factory: PolicyFactory = Box::new(move || {
        Box::new(LearnedPolicy::new(shared, ticks, ActMode::Mean, frame, 0)) as Box<dyn Policy + Send>
    });
    let requests = (0..config.episodes)
        .map(|i| EpisodeRequest {
            episode: i + 1,
            seed: config.seed.wrapping_add(i),
            orientation: config.orientation,
            stop_on_success: true,
            record: true,
        })
        .collect();
    let mut rerun = config.rerun.as_deref().map(|path| RerunWriter::create(path, &config.rig.cell)).transpose()?;
    let mut rerun_sink = rerun.as_mut();
    let found = Mutex::new((Vec::new(), Vec::new()));
    let started = Instant::now();
    run_episodes(
        &config.rig,
        factory,
        requests,
        |outcome| {
            let record = EpisodeRecord::of(outcome);
            on_episode(&record);
            if let Some(writer) = rerun_sink.as_mut() {
                writer.add(outcome);
            }
            if let Ok(mut f) = found.lock() {
                f.0.push(record);
                f.1.push(EpisodeFlips { episode: outcome.request.episode, flips: flips(&outcome.steps) });
            }
        },
        |_, _| {},
    )?;
    let (records, episodes) = found.into_inner().unwrap_or_default();
    let summary = Summary::of(&records, started.elapsed().as_secs_f64());
    let count = |kind: FlipKind| episodes.iter().flat_map(|e| &e.flips).filter(|f| f.kind == kind).count();
    let flips = FlipReport { drops: count(FlipKind::Drop), pokes: count(FlipKind::Poke), episodes };
    write(&config.out, &records, &summary, &flips)?;
    rerun.map(RerunWriter::finish).transpose()?;
    Ok(Evaluation { records, summary, flips })
}

fn write(out: &Path, records: &[EpisodeRecord], summary: &Summary, flips: &FlipReport) -> Result<(), Error> {
    report::write(out, records, summary)?;
    let json = serde_json::to_string_pretty(flips)?;
    write_atomic(&out.join("flips.json"), json.as_bytes())
}
