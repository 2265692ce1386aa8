//! One learner update of the paper's agents at their full size, on the widths of the paper's
//! features (an observation stack of 3 × 56 = 168 values, 5 action dimensions; the cell's own
//! features are 3 × 62 wide, which changes only the first layer's state part), batch 512 transitions
//! (128 segments of 4), 20 action samples per state.
//!
//! `cargo bench -p learner --bench agent_update`: criterion's median for single-task MPO
//! (256-256 networks) and for SAC-X + RHPO (seven tasks, 400-200 policy with 3 components,
//! 400-400 critic with seven heads of 300). `benches/nn-update-step/` holds the backend
//! comparison against PyTorch on the same MPO step.

use std::time::Duration;

use criterion::Criterion;
use learner::backend::Train;
use learner::replay::{Replay, Transition};
use learner::{Agent, Dims, LearnerConfig};
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};

const DIMS: Dims = Dims { observation: 168, action: 5 };

/// The cell's tasks: six intentions and the main task.
const TASKS: usize = 7;

/// A replay of random 600-step episodes, enough to sample from.
fn filled(tasks: usize) -> Replay {
    let mut replay = Replay::new(10_000);
    let mut rng = SmallRng::seed_from_u64(2);
    let mut random = |n: usize| (0..n).map(|_| rng.random_range(-1.0f32..1.0)).collect::<Vec<_>>();
    for episode in 0..4 {
        for t in 0..600 {
            let transition = Transition {
                episode,
                observation: random(DIMS.observation),
                action: random(DIMS.action),
                log_behaviour: -3.0,
                rewards: random(tasks),
                terminal: false,
                last: t == 599,
                next_observation: random(DIMS.observation),
            };
            replay.push(transition);
        }
    }
    replay
}

fn main() {
    let mut criterion =
        Criterion::default().sample_size(10).measurement_time(Duration::from_secs(20)).configure_from_args();
    let mut group = criterion.benchmark_group("agent_update");
    for (name, config) in [("mpo", LearnerConfig::mpo()), ("sacx_rhpo", LearnerConfig::sacx(TASKS))] {
        let replay = filled(config.tasks);
        let mut rng = SmallRng::seed_from_u64(3);
        let (segments, length) = (config.batch_segments, config.segment_length);
        let mut agent = Agent::<Train>::new(config, DIMS, 1).unwrap();
        group.bench_function(name, |b| {
            b.iter_batched(
                || replay.sample(segments, length, &mut rng).unwrap(),
                |batch| agent.update(&batch).unwrap(),
                criterion::BatchSize::LargeInput,
            )
        });
    }
    group.finish();
    criterion.final_summary();
}
