//! Recording an episode tick by tick, and replaying it to check it is bit-identical.
//!
//! A recording is JSON lines: a header (format, version, both configurations, the episode's
//! request), one line per tick (the observation and the action sent for it),
//! and the episode's end. f32 values survive JSON exactly (shortest round-trip formatting).
//! Replaying rebuilds a lockstep cell from the header, feeds the recorded actions back and checks
//! that every observation and the end come out identical, bit for bit.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use protocol::link::{Action, EpisodeEnd, EpisodeStart, ObservationMsg, OrientationRequest};
use rt_controller::ControllerConfig;
use serde::{Deserialize, Serialize};
use sim_target::CellConfig;

use crate::Error;
use crate::policy::{EpisodeOutcome, EpisodeRequest, Policy};
use crate::rig::{Clock, LinkKind, RigConfig, run_episodes};

const FORMAT: &str = "peg-recording";
const VERSION: u32 = 1;

#[derive(Serialize, Deserialize)]
struct Header {
    format: String,
    version: u32,
    controller: ControllerConfig,
    cell: CellConfig,
    episode: u32,
    seed: u32,
    orientation: OrientationRequest,
    stop_on_success: bool,
}

#[derive(Serialize, Deserialize)]
struct TickLine {
    observation: ObservationMsg,
    action: Option<Action>,
}

#[derive(Serialize, Deserialize)]
struct EndLine {
    end: EpisodeEnd,
}

/// One line of JSON.
fn line<T: Serialize>(value: &T) -> Result<String, Error> {
    let mut s = serde_json::to_string(value)?;
    s.push('\n');
    Ok(s)
}

/// Saves `outcome` (which must have been run with `record`) into `dir`; returns the file.
pub fn save(dir: &Path, config: &RigConfig, outcome: &EpisodeOutcome) -> Result<PathBuf, Error> {
    std::fs::create_dir_all(dir)?;
    let path = dir.join(format!("episode-{:06}.jsonl", outcome.start.tag.episode));
    let request = &outcome.request;
    let header = Header {
        format: FORMAT.into(),
        version: VERSION,
        controller: config.controller.clone(),
        cell: config.cell.clone(),
        episode: request.episode,
        seed: request.seed,
        orientation: request.orientation,
        stop_on_success: request.stop_on_success,
    };
    let mut text = line(&header)?;
    for step in &outcome.steps {
        text.push_str(&line(&TickLine { observation: step.observation, action: step.action })?);
    }
    text.push_str(&line(&EndLine { end: outcome.end })?);
    crate::report::write_atomic(&path, text.as_bytes())?;
    Ok(path)
}

struct Recorded {
    header: Header,
    ticks: Vec<TickLine>,
    end: EpisodeEnd,
}

fn load(path: &Path) -> Result<Recorded, Error> {
    let bad = |message: String| Error::Format { path: path.display().to_string(), message };
    let file = std::fs::File::open(path).map_err(|e| bad(e.to_string()))?;
    let mut lines = BufReader::new(file).lines();
    let read = |line: Option<std::io::Result<String>>| line.transpose().map_err(|e| Error::file(path, e));
    let first = read(lines.next())?.ok_or_else(|| bad("empty file".into()))?;
    let header: Header = serde_json::from_str(&first).map_err(|e| bad(format!("header: {e}")))?;
    if header.format != FORMAT || header.version != VERSION {
        return Err(bad(format!("not a {FORMAT} version {VERSION} file")));
    }
    let mut ticks = Vec::new();
    let mut end = None;
    for (n, line) in lines.enumerate() {
        let line = line.map_err(|e| Error::file(path, e))?;
        if let Ok(t) = serde_json::from_str::<TickLine>(&line) {
            ticks.push(t);
        } else {
            let e: EndLine = serde_json::from_str(&line).map_err(|e| bad(format!("line {}: {e}", n + 2)))?;
            end = Some(e.end);
        }
    }
    let end = end.ok_or_else(|| bad("no end line: the recording is incomplete".into()))?;
    Ok(Recorded { header, ticks, end })
}

/// Feeds the recorded actions back and compares what comes out.
struct ReplayPolicy {
    recorded: Vec<TickLine>,
    next: usize,
    mismatch: Arc<Mutex<Option<String>>>,
}

impl Policy for ReplayPolicy {
    fn begin_episode(&mut self, _start: &EpisodeStart) {}

    fn act(&mut self, obs: &ObservationMsg) -> Option<Action> {
        let Some(expected) = self.recorded.get(self.next) else {
            self.note(format!("tick {}: more observations than recorded", obs.tag.tick));
            return None;
        };
        self.next += 1;
        if bits(obs) != bits(&expected.observation) {
            self.note(format!("tick {}: the observation differs from the recording", obs.tag.tick));
        }
        expected.action
    }
}

impl ReplayPolicy {
    fn note(&self, message: String) {
        let mut m = self.mismatch.lock().unwrap_or_else(|e| e.into_inner());
        m.get_or_insert(message);
    }
}

/// The exact encoding of an observation (bitwise comparison, NaN-safe).
fn bits(obs: &ObservationMsg) -> Vec<u8> {
    postcard::to_stdvec(obs).unwrap_or_default()
}

/// Replays `path` and reports; an error if anything differs.
pub fn replay(path: &Path) -> Result<String, Error> {
    let recorded = load(path)?;
    let bad = |message: String| Error::Format { path: path.display().to_string(), message };
    let h = &recorded.header;
    h.controller.validate().map_err(|e| bad(e.to_string()))?;
    h.cell.validate().map_err(|e| bad(e.to_string()))?;
    let config = RigConfig {
        controller: h.controller.clone(),
        cell: h.cell.clone(),
        link: LinkKind::Inproc,
        clock: Clock::Lockstep,
        ..RigConfig::default()
    };
    let mismatch = Arc::new(Mutex::new(None));
    let ticks = recorded.ticks.len();
    let request = EpisodeRequest {
        episode: h.episode,
        seed: h.seed,
        orientation: h.orientation,
        stop_on_success: h.stop_on_success,
        record: false,
    };
    let policy = ReplayPolicy { recorded: recorded.ticks, next: 0, mismatch: mismatch.clone() };
    let end = Arc::new(Mutex::new(None));
    let end_sink = end.clone();
    run_episodes(
        &config,
        Box::new(move || Box::new(policy) as Box<dyn Policy + Send>),
        vec![request],
        move |outcome| *end_sink.lock().unwrap_or_else(|e| e.into_inner()) = Some(outcome.end),
        |_, _| {},
    )?;
    if let Some(m) = mismatch.lock().unwrap_or_else(|e| e.into_inner()).take() {
        return Err(bad(format!("replay diverged: {m}")));
    }
    let replayed = end.lock().unwrap_or_else(|e| e.into_inner()).take();
    if replayed != Some(recorded.end) {
        return Err(bad(format!("replay ended with {replayed:?}, the recording with {:?}", recorded.end)));
    }
    Ok(format!(
        "{}: {ticks} ticks replayed bit for bit, same end ({:?} at tick {})",
        path.display(),
        recorded.end.reason,
        recorded.end.tag.tick
    ))
}
