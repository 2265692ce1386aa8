//! `updates.csv`: what the learner's updates measured, every Nth update, so that a run shows why
//! it learns or does not: the critic's loss, each task's temperature, every KL of the M-step
//! beside its bound and its multiplier.
//!
//! Columns: `update, critic_loss, mean_target, log_likelihood`, then per task `temperature_T,
//! kl_e_step_T, taken_action_weight_T, kl_categorical_T, alpha_categorical_T`, then per action
//! dimension `kl_mean_D, alpha_mean_D, kl_std_D, alpha_std_D, policy_std_D`, then the bounds
//! `epsilon, epsilon_categorical, epsilon_mean, epsilon_std`.

use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};

use learner::{LearnerConfig, UpdateMetrics};

use crate::Error;
use crate::report::write_atomic;

/// The file's name in a run directory.
pub const FILE: &str = "updates.csv";
/// Where a resumed run keeps the rows of an `updates.csv` whose columns are not this build's.
pub const OLD_LAYOUT_FILE: &str = "updates-old-layout.csv";

/// The header for `task_names` and `action_dims` action dimensions.
pub fn header(task_names: &[&str], action_dims: usize) -> String {
    let mut columns: Vec<String> =
        ["update", "critic_loss", "mean_target", "log_likelihood"].map(String::from).to_vec();
    for task in task_names {
        for what in ["temperature", "kl_e_step", "taken_action_weight", "kl_categorical", "alpha_categorical"] {
            columns.push(format!("{what}_{task}"));
        }
    }
    for d in 0..action_dims {
        for what in ["kl_mean", "alpha_mean", "kl_std", "alpha_std", "policy_std"] {
            columns.push(format!("{what}_{d}"));
        }
    }
    columns.extend(["epsilon", "epsilon_categorical", "epsilon_mean", "epsilon_std"].map(String::from));
    columns.join(",")
}

/// One row, in the order of [`header`].
pub fn row(m: &UpdateMetrics, config: &LearnerConfig) -> String {
    let mut values = vec![m.critic_loss, m.mean_target, m.log_likelihood];
    for t in 0..m.temperature.len() {
        values.extend([
            m.temperature[t],
            m.kl_e_step[t],
            m.taken_action_weight[t],
            m.kl_categorical[t],
            m.alpha_categorical[t],
        ]);
    }
    for d in 0..m.kl_mean.len() {
        values.extend([m.kl_mean[d], m.alpha_mean[d], m.kl_std[d], m.alpha_std[d], m.policy_std[d]]);
    }
    values.extend([config.epsilon, config.epsilon_categorical, config.epsilon_mean, config.epsilon_std]);
    let fields: Vec<String> = values.iter().map(|v| format!("{v:.6e}")).collect();
    format!("{},{}", m.updates, fields.join(","))
}

/// `updates.csv`, open for appending.
pub struct UpdatesCsv {
    file: File,
    path: PathBuf,
    every: u64,
}

impl UpdatesCsv {
    /// Opens `DIR/updates.csv` to log every `every`th update, keeping only the rows of updates
    /// up to `updates_done` (a resumed run repeats the ones after its checkpoint) and starting
    /// the file with `header` if it is new or holds another header.
    pub fn open(dir: &Path, header: &str, every: u64, updates_done: u64) -> Result<Self, Error> {
        if every == 0 {
            return Err(Error::Usage("--update-metrics-every must be at least 1".into()));
        }
        let path = dir.join(FILE);
        let io = |e| Error::file(&path, e);
        let old = match std::fs::read_to_string(&path) {
            Ok(text) => text,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => String::new(),
            Err(e) => return Err(io(e)),
        };
        let mut lines = old.lines();
        let kept: Vec<&str> = match lines.next() {
            Some(first) if first == header => lines
                .take_while(|l| {
                    l.split(',').next().and_then(|u| u.parse::<u64>().ok()).is_some_and(|u| u <= updates_done)
                })
                .collect(),
            // Rows of another layout (an earlier build's columns) are kept aside, not dropped.
            Some(_) => {
                let aside = dir.join(OLD_LAYOUT_FILE);
                if aside.exists() {
                    return Err(Error::Usage(format!(
                        "{} has other columns than this build writes, and {} is taken: move one of them",
                        path.display(),
                        aside.display()
                    )));
                }
                std::fs::rename(&path, &aside).map_err(io)?;
                Vec::new()
            }
            None => Vec::new(),
        };
        let text: String = std::iter::once(header).chain(kept).map(|l| format!("{l}\n")).collect();
        write_atomic(&path, text.as_bytes())?;
        let file = OpenOptions::new().append(true).open(&path).map_err(io)?;
        Ok(Self { file, path, every })
    }

    /// Appends `metrics` if its update is one of those logged.
    pub fn record(&mut self, metrics: &UpdateMetrics, config: &LearnerConfig) -> Result<(), Error> {
        if !metrics.updates.is_multiple_of(self.every) {
            return Ok(());
        }
        writeln!(self.file, "{}", row(metrics, config)).map_err(|e| Error::file(&self.path, e))
    }
}

/// Made-up metrics of update `updates`, for tests.
#[cfg(test)]
pub(crate) fn example(updates: u64) -> UpdateMetrics {
    UpdateMetrics {
        updates,
        critic_loss: 1.0 / updates as f64,
        mean_target: 2.0,
        log_likelihood: -3.0,
        temperature: vec![1.0, 2.0],
        kl_e_step: vec![0.1, 0.09],
        taken_action_weight: vec![0.0, 0.0],
        kl_categorical: vec![1e-4, 2e-4],
        kl_mean: vec![1e-3],
        kl_std: vec![1e-6],
        alpha_categorical: vec![10.0, 11.0],
        alpha_mean: vec![9.0],
        alpha_std: vec![1000.0],
        policy_std: vec![0.5],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_match_the_header_and_a_resume_drops_rows_past_the_checkpoint() {
        let dir = std::env::temp_dir().join(format!("peg-updates-csv-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let config = LearnerConfig::sacx(2);
        let header = header(&["reach", "insert"], 1);
        let mut csv = UpdatesCsv::open(&dir, &header, 2, 0).unwrap();
        for u in 1..=6 {
            csv.record(&example(u), &config).unwrap();
        }
        drop(csv);
        let text = std::fs::read_to_string(dir.join(FILE)).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 4, "{text}");
        let columns = lines[0].split(',').count();
        assert!(lines.iter().all(|l| l.split(',').count() == columns));
        assert!(lines[0].contains("alpha_categorical_insert") && lines[0].contains("kl_std_0"));
        assert_eq!(lines[1].split(',').next(), Some("2"));
        // Resumed from a checkpoint at update 4: update 6's row goes.
        drop(UpdatesCsv::open(&dir, &header, 2, 4).unwrap());
        let text = std::fs::read_to_string(dir.join(FILE)).unwrap();
        assert_eq!(text.lines().last().unwrap().split(',').next(), Some("4"));
        assert!(UpdatesCsv::open(&dir, &header, 0, 4).is_err());
        // Another build's columns: its rows are kept aside, and a second time nothing is
        // overwritten.
        let other = header.replace("log_likelihood", "log_likelihood,step_fraction");
        drop(UpdatesCsv::open(&dir, &other, 2, 4).unwrap());
        assert_eq!(std::fs::read_to_string(dir.join(OLD_LAYOUT_FILE)).unwrap(), text);
        assert!(UpdatesCsv::open(&dir, &header, 2, 4).is_err(), "the rows kept aside were overwritten");
        assert_eq!(std::fs::read_to_string(dir.join(OLD_LAYOUT_FILE)).unwrap(), text);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
