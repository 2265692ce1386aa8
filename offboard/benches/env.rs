//! Ticks per second of the same episodes through the threaded lockstep rig (`peg run`'s way: a
//! policy thread behind the learner link) and through the step-by-step environment that the
//! Python package wraps, driven from this thread.
//!
//! ```sh
//! cargo bench -p offboard --bench env -- [EPISODES] [ROUNDS]   # 4 3
//! ```
//!
//! Each episode starts from seed 100000 + i with a random orientation and plays [`PATTERN`]: a
//! fixed schedule of box actions, exact in `f32`, which `python/bench/speed.py` plays too, so
//! both sides run bit-identical episodes (the total ticks printed must agree). Each round times
//! both ways side by side; the last lines are medians. `speed.py` runs this and the Python
//! environment in turn and compares them.

mod common;

use std::time::Instant;

use offboard::env::{ACTION_WIDTH, Env};
use offboard::features::from_box;
use offboard::policy::{EpisodeRequest, Policy};
use offboard::rig::{RigConfig, run_episodes};
use protocol::link::{Action, EpisodeStart, ObservationMsg, OrientationRequest};

use common::median;

/// Box actions, each held for 10 ticks in turn: down towards the basket, fingers closing, up,
/// sideways with a turn, fingers opening. Keep equal to `PATTERN` in `python/bench/speed.py`.
const PATTERN: [[f32; ACTION_WIDTH]; 6] = [
    [0.0, 0.0, -0.5, 0.0, 0.0],
    [0.25, 0.0, -0.25, 0.0, 0.5],
    [0.0, -0.25, 0.5, 0.5, 0.0],
    [-0.5, 0.25, 0.0, -0.5, 0.0],
    [0.0, 0.5, -0.25, 0.0, -0.5],
    [0.25, -0.5, 0.25, 0.25, 0.0],
];

/// The first seed.
const FIRST_SEED: u32 = 100_000;

/// The pattern's action at `tick`.
fn scheduled(tick: u32) -> [f32; ACTION_WIDTH] {
    PATTERN[(tick / 10) as usize % PATTERN.len()]
}

/// Plays the pattern from its own thread, as the rig's policies do.
struct Pattern {
    config: RigConfig,
}

impl Policy for Pattern {
    fn begin_episode(&mut self, _: &EpisodeStart) {}

    fn act(&mut self, obs: &ObservationMsg) -> Option<Action> {
        Some(from_box(&scheduled(obs.tag.tick), &self.config.controller.action))
    }
}

/// Ticks of `episodes` episodes through the threaded rig, and the seconds they took.
fn through_rig(config: &RigConfig, episodes: u32) -> (u64, f64) {
    let policy = Pattern { config: config.clone() };
    let requests = (0..episodes)
        .map(|i| EpisodeRequest {
            episode: i + 1,
            seed: FIRST_SEED + i,
            orientation: OrientationRequest::Random,
            stop_on_success: false,
            record: false,
        })
        .collect();
    let mut ticks = 0u64;
    let started = Instant::now();
    let run = run_episodes(
        config,
        Box::new(move || Box::new(policy)),
        requests,
        |o| ticks += u64::from(o.end.tag.tick),
        |_, _| {},
    );
    let seconds = started.elapsed().as_secs_f64();
    if let Err(e) = run {
        eprintln!("env bench: the rig stopped: {e}");
        std::process::exit(1);
    }
    (ticks, seconds)
}

/// Ticks of the same episodes through the environment, and the seconds they took. An episode
/// counts the tick of its last transition, which is the tick the rig reports its end at.
fn through_env(config: &RigConfig, episodes: u32) -> (u64, f64) {
    let run = || -> Result<(u64, f64), offboard::Error> {
        let mut env = Env::new(config)?;
        let mut ticks = 0u64;
        let started = Instant::now();
        for i in 0..episodes {
            let mut t = env.reset(FIRST_SEED + i, OrientationRequest::Random)?;
            while !(t.terminated() || t.truncated()) {
                t = env.step(&scheduled(t.tick))?;
            }
            ticks += u64::from(t.tick);
        }
        Ok((ticks, started.elapsed().as_secs_f64()))
    };
    run().unwrap_or_else(|e| {
        eprintln!("env bench: the environment stopped: {e}");
        std::process::exit(1);
    })
}

fn main() {
    // `cargo bench` passes `--bench`; the rest are ours.
    let args: Vec<String> = std::env::args().skip(1).filter(|a| !a.starts_with("--")).collect();
    let number = |i: usize, default: u32| match args.get(i).map(|a| a.parse::<u32>()) {
        None => default,
        Some(Ok(n)) if n > 0 => n,
        Some(_) => {
            eprintln!("env bench: usage: env [EPISODES] [ROUNDS], both whole numbers above 0");
            std::process::exit(2);
        }
    };
    let (episodes, rounds) = (number(0, 4), number(1, 3));
    let config = RigConfig::default();
    let (mut rig_rates, mut env_rates) = (Vec::new(), Vec::new());
    for round in 1..=rounds {
        let (rig_ticks, rig_seconds) = through_rig(&config, episodes);
        let (env_ticks, env_seconds) = through_env(&config, episodes);
        if rig_ticks != env_ticks {
            eprintln!(
                "env bench: the rig ran {rig_ticks} ticks and the environment {env_ticks}: not the same episodes"
            );
            std::process::exit(1);
        }
        let (rig, env) = (rig_ticks as f64 / rig_seconds, env_ticks as f64 / env_seconds);
        println!("round {round}: {rig_ticks} ticks; rig {rig:.0} ticks/s, environment {env:.0} ticks/s");
        rig_rates.push(rig);
        env_rates.push(env);
    }
    println!("median rig ticks/s: {:.1}", median(rig_rates));
    println!("median environment ticks/s: {:.1}", median(env_rates));
}
