//! Per-episode records and the run summary: `episodes.jsonl`, `summary.json`, and the table.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use protocol::link::EndReason;
use serde::Serialize;
use sim_target::truth::{TipOrientation, tip_orientation};

use crate::Error;
use crate::policy::EpisodeOutcome;
use crate::pose::isometry;

/// One line of `episodes.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EpisodeRecord {
    /// Episode id.
    pub episode: u32,
    /// Seed of the cell's reset.
    pub seed: u32,
    /// Tip orientation in the first observation.
    pub initial_orientation: TipOrientation,
    /// Insert held for 20 ticks.
    pub success: bool,
    /// Tick of the first insertion, if any.
    pub ticks_to_insert: Option<u32>,
    /// Tick at which the success was reached, if it was.
    pub success_tick: Option<u32>,
    /// Reorientation attempts the policy made.
    pub reorientations: u32,
    /// Why the episode ended.
    pub end_reason: String,
    /// Tick at which it ended.
    pub end_tick: u32,
    /// The controller's counters.
    pub actions_missed: u32,
    /// The controller's counters.
    pub qp_fallbacks: u32,
}

/// A stable name for an end reason.
pub fn reason_name(reason: EndReason) -> String {
    match reason {
        EndReason::Steps => "steps".into(),
        EndReason::WrenchLimit => "wrench_limit".into(),
        EndReason::Watchdog => "watchdog".into(),
        EndReason::Stopped => "stopped".into(),
        EndReason::Fault(f) => format!("fault:{f:?}").to_lowercase(),
    }
}

impl EpisodeRecord {
    /// The record of an outcome; the initial orientation comes from its first observation.
    pub fn of(outcome: &EpisodeOutcome) -> Self {
        let first_peg = outcome.first.map(|o| o.observation.peg_pose).unwrap_or_default();
        Self {
            episode: outcome.start.tag.episode,
            seed: outcome.start.seed,
            initial_orientation: tip_orientation(&isometry(&first_peg)),
            success: outcome.success.succeeded(),
            ticks_to_insert: outcome.success.first_insert,
            success_tick: outcome.success.succeeded_at,
            reorientations: outcome.reorientations,
            end_reason: reason_name(outcome.end.reason),
            end_tick: outcome.end.tag.tick,
            actions_missed: outcome.end.counters.actions_missed,
            qp_fallbacks: outcome.end.counters.qp_fallbacks,
        }
    }

    /// One human-readable line.
    pub fn line(&self) -> String {
        format!(
            "episode {:>4}  seed {:>10}  {:<5}  {:<7}  insert at {:>5}  reorient {:>2}  end {} @{}",
            self.episode,
            self.seed,
            match self.initial_orientation {
                TipOrientation::Right => "right",
                TipOrientation::Wrong => "wrong",
            },
            if self.success { "success" } else { "fail" },
            self.ticks_to_insert.map_or("-".into(), |t| t.to_string()),
            self.reorientations,
            self.end_reason,
            self.end_tick,
        )
    }
}

/// `summary.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Summary {
    /// Episodes run.
    pub episodes: usize,
    /// Fraction that succeeded.
    pub success_rate: f64,
    /// Fraction of the right-orientation episodes that succeeded.
    pub success_rate_right: f64,
    /// Fraction of the wrong-orientation episodes that succeeded.
    pub success_rate_wrong: f64,
    /// Episodes that started with the tip right.
    pub episodes_right: usize,
    /// Episodes that started with the tip wrong.
    pub episodes_wrong: usize,
    /// Mean tick of the first insertion over the successful episodes.
    pub mean_ticks_to_insert: Option<f64>,
    /// End reason → count.
    pub end_reasons: BTreeMap<String, usize>,
    /// Episodes ended by the wrench limit.
    pub wrench_terminations: usize,
    /// Mean reorientation attempts per wrong-orientation episode.
    pub mean_reorientations_wrong: Option<f64>,
    /// Wall-clock seconds per episode.
    pub seconds_per_episode: f64,
}

fn rate(hits: usize, n: usize) -> f64 {
    if n == 0 { 0.0 } else { hits as f64 / n as f64 }
}

impl Summary {
    /// The summary of `records`, which took `seconds` of wall time.
    pub fn of(records: &[EpisodeRecord], seconds: f64) -> Self {
        let of = |o: TipOrientation| records.iter().filter(move |r| r.initial_orientation == o);
        let right = of(TipOrientation::Right).count();
        let wrong = of(TipOrientation::Wrong).count();
        let succeeded: Vec<&EpisodeRecord> = records.iter().filter(|r| r.success).collect();
        let mut end_reasons = BTreeMap::new();
        for r in records {
            *end_reasons.entry(r.end_reason.clone()).or_insert(0) += 1;
        }
        let mean = |v: Vec<f64>| if v.is_empty() { None } else { Some(v.iter().sum::<f64>() / v.len() as f64) };
        Self {
            episodes: records.len(),
            success_rate: rate(succeeded.len(), records.len()),
            success_rate_right: rate(of(TipOrientation::Right).filter(|r| r.success).count(), right),
            success_rate_wrong: rate(of(TipOrientation::Wrong).filter(|r| r.success).count(), wrong),
            episodes_right: right,
            episodes_wrong: wrong,
            mean_ticks_to_insert: mean(succeeded.iter().filter_map(|r| r.ticks_to_insert).map(f64::from).collect()),
            wrench_terminations: end_reasons.get("wrench_limit").copied().unwrap_or(0),
            end_reasons,
            mean_reorientations_wrong: mean(of(TipOrientation::Wrong).map(|r| f64::from(r.reorientations)).collect()),
            seconds_per_episode: if records.is_empty() { 0.0 } else { seconds / records.len() as f64 },
        }
    }

    /// The summary as a table.
    pub fn table(&self) -> String {
        let pct = |x: f64| format!("{:.1} %", 100.0 * x);
        let mut rows: Vec<(String, String)> = vec![
            ("episodes".into(), self.episodes.to_string()),
            ("success rate".into(), pct(self.success_rate)),
            (format!("  tip right ({})", self.episodes_right), pct(self.success_rate_right)),
            (format!("  tip wrong ({})", self.episodes_wrong), pct(self.success_rate_wrong)),
            ("mean ticks to insert".into(), self.mean_ticks_to_insert.map_or("-".into(), |m| format!("{m:.0}"))),
            ("reorientations (wrong)".into(), self.mean_reorientations_wrong.map_or("-".into(), |m| format!("{m:.2}"))),
            ("wrench terminations".into(), self.wrench_terminations.to_string()),
            ("seconds per episode".into(), format!("{:.2}", self.seconds_per_episode)),
        ];
        rows.extend(self.end_reasons.iter().map(|(k, v)| (format!("end: {k}"), v.to_string())));
        let mut t = String::new();
        for (k, v) in rows {
            let _ = writeln!(t, "  {k:<24} {v:>10}");
        }
        t
    }
}

/// Writes `episodes.jsonl` and `summary.json` into `dir`, atomically each.
pub fn write(dir: &Path, records: &[EpisodeRecord], summary: &Summary) -> Result<(), Error> {
    std::fs::create_dir_all(dir).map_err(|e| Error::file(dir, e))?;
    let mut lines = String::new();
    for r in records {
        lines.push_str(&serde_json::to_string(r)?);
        lines.push('\n');
    }
    write_atomic(&dir.join("episodes.jsonl"), lines.as_bytes())?;
    let json = serde_json::to_string_pretty(summary)?;
    write_atomic(&dir.join("summary.json"), json.as_bytes())
}

/// Writes a file so that readers see either the old or the new contents, never a mix,
/// and so that the new contents survive a power cut once this returns: the file is synced
/// before the rename, and its directory after it (the rename lives in the directory).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), Error> {
    use std::io::Write;
    let tmp = path.with_extension("tmp");
    let written = std::fs::File::create(&tmp).and_then(|mut f| {
        f.write_all(bytes)?;
        f.sync_all()
    });
    if let Err(e) = written {
        // A full disk leaves part of the new contents: give the space back; the old file stays.
        let _ = std::fs::remove_file(&tmp);
        return Err(Error::file(&tmp, e));
    }
    std::fs::rename(&tmp, path).map_err(|e| Error::file(path, e))?;
    let dir = match path.parent() {
        Some(parent) if !parent.as_os_str().is_empty() => parent,
        _ => Path::new("."),
    };
    std::fs::File::open(dir).and_then(|d| d.sync_all()).map_err(|e| Error::file(dir, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn write_atomic_replaces_the_file_and_leaves_no_temporary() {
        let dir = std::env::temp_dir().join(format!("peg-write-atomic-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("state.json");
        write_atomic(&path, b"old").unwrap();
        write_atomic(&path, b"new contents").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"new contents");
        let names: Vec<_> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(names, vec![std::ffi::OsString::from("state.json")]);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn write_atomic_into_a_missing_directory_is_an_error_naming_the_file() {
        let path = std::env::temp_dir().join(format!("peg-no-such-dir-{}", std::process::id())).join("a.json");
        let error = write_atomic(&path, b"x").unwrap_err();
        assert!(matches!(error, Error::File { .. }), "{error:?}");
        assert!(error.to_string().contains(&path.with_extension("tmp").display().to_string()), "{error}");
    }
}
