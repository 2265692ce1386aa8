//! `peg values`: what a trained critic predicts along recorded episodes, to see whether it
//! foresees how they end.
//!
//! Every transition of a replay log gets each task's value `Q(s, a)` under a checkpoint's
//! critic, written beside its rewards to a CSV file (columns `index, episode, step, steps_left,
//! end`, then `q_T` and `r_T` per task). `end` is `terminal` for an episode stopped in a
//! terminal state (the wrench limit), `cut` for one ended otherwise (time limit, success, a
//! lost cell), `open` for one the log ends inside. The summary compares the mean values of
//! terminal and other episodes by how many steps were left before their end: a critic that
//! learned what a terminal stop costs values the last steps before one far below the rest.
//! The `episode` column is replay's episode id, whose high 32 bits count the run's resumes.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;

use learner::replay::Transition;
use learner::replay_log::ReplayLog;

use crate::Error;
use crate::checkpoint;
use crate::rewards::Task;

/// How an episode of the log ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EpisodeEnd {
    /// In a terminal state: no value beyond it.
    Terminal,
    /// By the time limit, a stop or a lost cell: value goes on beyond it.
    Cut,
    /// The log ends inside it.
    Open,
}

impl EpisodeEnd {
    fn name(self) -> &'static str {
        match self {
            Self::Terminal => "terminal",
            Self::Cut => "cut",
            Self::Open => "open",
        }
    }
}

/// Bins of steps left before an episode's end, for the summary: `[low, high]`, inclusive.
pub const STEPS_LEFT_BINS: [(usize, usize); 5] = [(1, 1), (2, 5), (6, 20), (21, 100), (101, usize::MAX)];

/// Mean values per task, for terminal and for cut episodes, by [`STEPS_LEFT_BINS`].
#[derive(Debug, Clone, PartialEq)]
pub struct ValuesSummary {
    /// The tasks' names, in the critic's order.
    pub tasks: Vec<&'static str>,
    /// Transitions valued.
    pub transitions: usize,
    /// Episodes that ended in a terminal state, and those cut.
    pub episodes: [usize; 2],
    /// `[terminal, cut][bin]`: the transitions in it and each task's mean value (NaN if none).
    pub bins: [Vec<(usize, Vec<f64>)>; 2],
}

/// Rows valued per critic call: enough to batch, few enough to keep memory flat.
const CHUNK: usize = 4096;

/// Values the transitions of `replay` from the `skip`th on with the critic of `checkpoint`,
/// writes them to `out` (CSV) and summarises them.
pub fn critic_values(checkpoint: &Path, replay: &Path, skip: usize, out: &Path) -> Result<ValuesSummary, Error> {
    let agent = checkpoint::load(checkpoint)?;
    let tasks = agent.config().tasks;
    let names: Vec<&'static str> = match tasks {
        1 => vec!["shaped"],
        n if n == Task::ALL.len() => Task::ALL.iter().map(|t| t.name()).collect(),
        n => return Err(Error::Usage(format!("{}: a critic of {n} tasks is not this cell's", checkpoint.display()))),
    };
    let transitions = ReplayLog::read(replay)?.transitions;
    let Some(transitions) = transitions.get(skip..).filter(|t| !t.is_empty()) else {
        return Err(Error::Usage(format!(
            "{}: --skip {skip} leaves none of its {} transitions",
            replay.display(),
            transitions.len()
        )));
    };
    if let Some(t) = transitions.iter().find(|t| t.rewards.len() != tasks) {
        return Err(Error::Usage(format!(
            "{}: episode {} is scored with {} rewards, the critic of {} with {tasks}",
            replay.display(),
            t.episode,
            t.rewards.len(),
            checkpoint.display()
        )));
    }
    let mut q = Vec::with_capacity(transitions.len() * tasks);
    for chunk in transitions.chunks(CHUNK) {
        let states: Vec<f32> = chunk.iter().flat_map(|t| t.observation.iter().copied()).collect();
        let actions: Vec<f32> = chunk.iter().flat_map(|t| t.action.iter().copied()).collect();
        q.extend(agent.q_values(&states, &actions)?);
    }
    let places = episode_places(transitions);
    write_csv(out, &names, skip, transitions, &places, &q)?;
    Ok(summarise(names, &places, &q))
}

/// Each transition's step in its episode, the steps left to the episode's end (1 for its last),
/// and how the episode ended; episodes are the runs of transitions up to one marked `last`.
pub fn episode_places(transitions: &[Transition]) -> Vec<(usize, usize, EpisodeEnd)> {
    let mut places = Vec::with_capacity(transitions.len());
    let mut start = 0;
    for (i, t) in transitions.iter().enumerate() {
        let closing = t.last || i + 1 == transitions.len();
        if closing {
            let end = match (t.last, t.terminal) {
                (true, true) => EpisodeEnd::Terminal,
                (true, false) => EpisodeEnd::Cut,
                (false, _) => EpisodeEnd::Open,
            };
            let length = i + 1 - start;
            places.extend((0..length).map(|step| (step, length - step, end)));
            start = i + 1;
        }
    }
    places
}

fn write_csv(
    out: &Path,
    names: &[&str],
    skip: usize,
    transitions: &[Transition],
    places: &[(usize, usize, EpisodeEnd)],
    q: &[f32],
) -> Result<(), Error> {
    let file = File::create(out).map_err(|e| Error::file(out, e))?;
    let mut csv = BufWriter::new(file);
    let columns: Vec<String> = ["index", "episode", "step", "steps_left", "end"]
        .map(String::from)
        .into_iter()
        .chain(names.iter().map(|n| format!("q_{n}")))
        .chain(names.iter().map(|n| format!("r_{n}")))
        .collect();
    let mut write = || -> std::io::Result<()> {
        writeln!(csv, "{}", columns.join(","))?;
        for (i, (t, &(step, left, end))) in transitions.iter().zip(places).enumerate() {
            write!(csv, "{},{},{step},{left},{}", skip + i, t.episode, end.name())?;
            for value in q[i * names.len()..][..names.len()].iter().chain(&t.rewards) {
                write!(csv, ",{value:.4}")?;
            }
            writeln!(csv)?;
        }
        csv.flush()
    };
    write().map_err(|e| Error::file(out, e))
}

fn summarise(tasks: Vec<&'static str>, places: &[(usize, usize, EpisodeEnd)], q: &[f32]) -> ValuesSummary {
    let n = tasks.len();
    let mut sums = [(); 2].map(|_| vec![(0usize, vec![0.0f64; n]); STEPS_LEFT_BINS.len()]);
    for (i, &(_, left, end)) in places.iter().enumerate() {
        let kind = match end {
            EpisodeEnd::Terminal => 0,
            EpisodeEnd::Cut => 1,
            EpisodeEnd::Open => continue,
        };
        let Some(bin) = STEPS_LEFT_BINS.iter().position(|&(low, high)| (low..=high).contains(&left)) else { continue };
        let (count, totals) = &mut sums[kind][bin];
        *count += 1;
        for (total, &value) in totals.iter_mut().zip(&q[i * n..][..n]) {
            *total += f64::from(value);
        }
    }
    let episodes = [EpisodeEnd::Terminal, EpisodeEnd::Cut]
        .map(|kind| places.iter().filter(|&&(step, _, end)| step == 0 && end == kind).count());
    let bins = sums.map(|kind| {
        kind.into_iter()
            .map(|(count, totals)| (count, totals.into_iter().map(|t| t / count as f64).collect()))
            .collect()
    });
    ValuesSummary { tasks, transitions: places.len(), episodes, bins }
}

impl std::fmt::Display for ValuesSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "{} transitions; {} episodes ended terminal, {} cut. Mean Q by steps left before the end:",
            self.transitions, self.episodes[0], self.episodes[1]
        )?;
        writeln!(f, "| end | steps left | transitions | {} |", self.tasks.join(" | "))?;
        writeln!(f, "|---|---|---|{}", "---|".repeat(self.tasks.len()))?;
        for (kind, bins) in ["terminal", "cut"].iter().zip(&self.bins) {
            for (&(low, high), (count, means)) in STEPS_LEFT_BINS.iter().zip(bins) {
                let span = match (low, high) {
                    (l, h) if l == h => l.to_string(),
                    (l, usize::MAX) => format!("{l}+"),
                    (l, h) => format!("{l}–{h}"),
                };
                let values: Vec<String> = means.iter().map(|m| format!("{m:.1}")).collect();
                writeln!(f, "| {kind} | {span} | {count} | {} |", values.join(" | "))?;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn step(last: bool, terminal: bool) -> Transition {
        Transition {
            episode: 1,
            observation: Vec::new(),
            action: Vec::new(),
            log_behaviour: 0.0,
            rewards: Vec::new(),
            terminal,
            last,
            next_observation: Vec::new(),
        }
    }

    #[test]
    fn episodes_are_the_runs_up_to_each_last_step_and_keep_how_they_ended() {
        let log = [step(false, false), step(true, true), step(true, false), step(false, false), step(false, false)];
        let places = episode_places(&log);
        use EpisodeEnd::*;
        assert_eq!(places, [(0, 2, Terminal), (1, 1, Terminal), (0, 1, Cut), (0, 2, Open), (1, 1, Open)]);
    }

    #[test]
    fn the_summary_bins_values_by_steps_left_and_leaves_open_episodes_out() {
        use EpisodeEnd::*;
        let places = [(0, 2, Terminal), (1, 1, Terminal), (0, 1, Cut), (0, 1, Open)];
        let summary = summarise(vec!["shaped"], &places, &[10.0, 2.0, 50.0, 99.0]);
        assert_eq!(summary.episodes, [1, 1]);
        assert_eq!(summary.bins[0][0], (1, vec![2.0]), "the terminal episode's last step");
        assert_eq!(summary.bins[0][1], (1, vec![10.0]), "two steps before its end");
        assert_eq!(summary.bins[1][0], (1, vec![50.0]));
        assert!(summary.bins[1][1].1[0].is_nan(), "no cut transition two steps before an end");
    }
}
