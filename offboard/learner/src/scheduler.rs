//! SAC-X's schedulers: which intention acts in each of the episode's segments (the paper: up to
//! three intentions per 600-tick episode, so three segments of 200 ticks).
//!
//! - SAC-U picks uniformly.
//! - SAC-Q keeps a table of Monte-Carlo estimates `Q(prefix, task)` of the main task's return
//!   from a segment to the episode's end, given the intentions chosen before it, and picks by
//!   Boltzmann `P(task | prefix) ∝ exp(Q(prefix, task) / τ)`. The return is the undiscounted sum
//!   of the main reward over the remaining segments.

use std::collections::HashMap;

use rand::Rng;
use serde::{Deserialize, Serialize};

/// How a scheduler is set up.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SchedulerConfig {
    /// Number of tasks (intentions and the main task).
    pub tasks: usize,
    /// Segments per episode.
    pub segments: usize,
    /// SAC-Q's Boltzmann temperature (in units of the main return).
    pub temperature: f64,
    /// SAC-U instead of SAC-Q.
    pub uniform: bool,
}

impl SchedulerConfig {
    /// SAC-Q over `tasks` tasks with the paper's three intentions per episode.
    pub fn sac_q(tasks: usize) -> Self {
        Self { tasks, segments: 3, temperature: 0.1, uniform: false }
    }
}

/// A SAC-Q (or SAC-U) scheduler.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Scheduler {
    config: SchedulerConfig,
    /// `prefix → per task (mean return, visits)`.
    #[serde(with = "table_as_pairs")]
    table: HashMap<Vec<usize>, Vec<(f64, u64)>>,
}

/// The table as a list of pairs: formats such as JSON allow only strings as map keys.
mod table_as_pairs {
    use std::collections::HashMap;

    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    type Table = HashMap<Vec<usize>, Vec<(f64, u64)>>;

    pub fn serialize<S: Serializer>(table: &Table, serializer: S) -> Result<S::Ok, S::Error> {
        let mut pairs: Vec<_> = table.iter().collect();
        pairs.sort_by(|a, b| a.0.cmp(b.0));
        pairs.serialize(serializer)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(deserializer: D) -> Result<Table, D::Error> {
        Ok(Vec::<(Vec<usize>, Vec<(f64, u64)>)>::deserialize(deserializer)?.into_iter().collect())
    }
}

impl Scheduler {
    /// A scheduler that knows nothing yet.
    pub fn new(config: SchedulerConfig) -> Self {
        Self { config, table: HashMap::new() }
    }

    /// The configuration.
    pub fn config(&self) -> &SchedulerConfig {
        &self.config
    }

    /// The estimated main return of each task after `prefix` (0 where never tried).
    pub fn values(&self, prefix: &[usize]) -> Vec<f64> {
        match self.table.get(prefix) {
            Some(row) => row.iter().map(|(v, _)| *v).collect(),
            None => vec![0.0; self.config.tasks],
        }
    }

    /// The probability of each task after `prefix`.
    pub fn probabilities(&self, prefix: &[usize]) -> Vec<f64> {
        let n = self.config.tasks;
        if self.config.uniform {
            return vec![1.0 / n as f64; n];
        }
        let values = self.values(prefix);
        let tau = self.config.temperature.max(1e-9);
        let max = values.iter().fold(f64::NEG_INFINITY, |m, &v| m.max(v));
        let exp: Vec<f64> = values.iter().map(|v| ((v - max) / tau).exp()).collect();
        let total: f64 = exp.iter().sum();
        exp.iter().map(|e| e / total).collect()
    }

    /// The intention for the next segment, given those chosen before it this episode.
    pub fn choose(&self, prefix: &[usize], rng: &mut impl Rng) -> usize {
        let p = self.probabilities(prefix);
        let u: f64 = rng.random();
        let mut acc = 0.0;
        for (task, pi) in p.iter().enumerate() {
            acc += pi;
            if u < acc {
                return task;
            }
        }
        p.len() - 1
    }

    /// The most valued task after `prefix`.
    pub fn greedy(&self, prefix: &[usize]) -> usize {
        let values = self.values(prefix);
        (0..values.len()).fold(0, |best, t| if values[t] > values[best] { t } else { best })
    }

    /// Learns from one episode: the intentions it ran, and the main task's return in each of
    /// their segments.
    pub fn update(&mut self, sequence: &[usize], segment_returns: &[f64]) {
        let tasks = self.config.tasks;
        for h in 0..sequence.len().min(segment_returns.len()) {
            if sequence[h] >= tasks || !segment_returns[h..].iter().all(|r| r.is_finite()) {
                return;
            }
            let to_go: f64 = segment_returns[h..].iter().sum();
            let row = self.table.entry(sequence[..h].to_vec()).or_insert_with(|| vec![(0.0, 0); tasks]);
            let (mean, visits) = &mut row[sequence[h]];
            *visits += 1;
            *mean += (to_go - *mean) / *visits as f64;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    /// The cell's seven tasks, as the schedulers see them: indices.
    const TASKS: usize = 7;
    const REACH: usize = 0;
    const GRASP: usize = 2;
    const INSERT: usize = 6;

    /// A synthetic bandit: the main task pays in the second segment after reach then grasp, and
    /// most in the third if insert follows them.
    fn main_returns(sequence: &[usize]) -> Vec<f64> {
        let (reach, grasp, insert) = (REACH, GRASP, INSERT);
        let prepared = sequence[0] == reach && sequence[1] == grasp;
        vec![0.0, if prepared { 1.0 } else { 0.0 }, if prepared && sequence[2] == insert { 2.0 } else { 0.0 }]
    }

    fn train(config: SchedulerConfig, episodes: usize) -> (Scheduler, f64) {
        let mut scheduler = Scheduler::new(config);
        let mut rng = rand::rngs::SmallRng::seed_from_u64(3);
        let mut late_return = 0.0;
        for e in 0..episodes {
            let mut sequence = Vec::new();
            for _ in 0..3 {
                let task = scheduler.choose(&sequence, &mut rng);
                sequence.push(task);
            }
            let returns = main_returns(&sequence);
            if e >= episodes - 500 {
                late_return += returns.iter().sum::<f64>() / 500.0;
            }
            scheduler.update(&sequence, &returns);
        }
        (scheduler, late_return)
    }

    #[test]
    fn sac_q_comes_to_prefer_the_sequence_with_the_higher_main_return() {
        let (q, q_return) = train(SchedulerConfig::sac_q(TASKS), 4000);
        let (reach, grasp, insert) = (REACH, GRASP, INSERT);
        assert_eq!(q.greedy(&[]), reach);
        assert_eq!(q.greedy(&[reach]), grasp);
        assert_eq!(q.greedy(&[reach, grasp]), insert);
        assert!(q.probabilities(&[reach, grasp])[insert] > 0.9);
        let (_, u_return) = train(SchedulerConfig { uniform: true, ..SchedulerConfig::sac_q(TASKS) }, 4000);
        assert!(q_return > 5.0 * u_return, "SAC-Q {q_return} vs SAC-U {u_return}");
    }

    #[test]
    fn sac_u_is_uniform_and_bad_episodes_are_ignored() {
        let mut u = Scheduler::new(SchedulerConfig { uniform: true, ..SchedulerConfig::sac_q(TASKS) });
        assert!(u.probabilities(&[]).iter().all(|p| (p - 1.0 / 7.0).abs() < 1e-12));
        u.update(&[99, 0, 0], &[1.0, 1.0, 1.0]);
        u.update(&[0, 0, 0], &[f64::NAN, 1.0, 1.0]);
        assert_eq!(u.values(&[]), vec![0.0; 7]);
    }
}
