//! Whole scripted episodes as `peg run` runs them, timed by what the physics was doing, and how
//! actors scale.
//!
//! ```sh
//! cargo bench -p offboard --bench episodes -- [EPISODES] [CELL_CONFIG]
//! ```
//!
//! EPISODES per orientation, default 20; CELL_CONFIG a cell configuration (TOML, as
//! `sim_target::CellConfig` reads it) to time instead of the defaults, for instance the earlier
//! physics steps: `[physics]` with `dt = 0.0005`, `steps_per_tick = 100`, `solver_iterations = 6`.
//!
//! 1. **Phases.** One actor runs EPISODES scripted episodes with the tip right, then EPISODES
//!    with it wrong (seeds from 100000, each stopping at its success, as
//!    `peg run --seed 100000 --orientation …` does), through the lockstep rig: the controller,
//!    the expert and the cell's physics. Each tick's wall time goes to the phase the cell was in
//!    when the tick began (see [`Phase`]); the table gives each phase's ticks, mean wall time per
//!    tick and real-time factor (50 ms over that), then the whole episodes', resets included.
//!    The actor's thread is pinned to one core (the lowest the process may run on), as a figure
//!    for "one core" should be: left free, the scheduler moves it between cores, and on a small
//!    machine that made its ticks about a third slower and far noisier.
//! 2. **Scaling.** Environment ticks per second of the same mix, all actors together: one actor
//!    thread, two threads in one process (each with its own cell and controller), and two
//!    processes (this benchmark started twice as `scale-worker`), in three alternating rounds,
//!    with the medians of their ratios to one actor. None of these is pinned: the ratios compare
//!    actors placed as the operating system places them.

mod common;

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use nix::sched::{CpuSet, sched_getaffinity, sched_setaffinity};
use nix::unistd::Pid;

use offboard::expert::{ExpertConfig, ExpertGeometry, ScriptedExpert};
use offboard::policy::{EpisodeRequest, Policy};
use offboard::rig::{PolicyFactory, RigConfig, run_episodes};
use protocol::link::OrientationRequest;
use sim_target::config::CONTROL_TICK;
use sim_target::{Cell, CellConfig};

use common::median;

/// Seed of the first episode of each orientation.
const FIRST_SEED: u32 = 100_000;

/// What the cell was doing when a tick began.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    /// Nothing touches the gripper and the peg lies still: the arm moves in free air.
    Free,
    /// The gripper touches nothing and the peg moves: it falls, slides or rolls.
    PegMoving,
    /// The gripper touches the peg (or the scenery), the tip outside the hole.
    Holding,
    /// The tip is past the socket's front face: in the hole, for the scripted expert.
    InHole,
}

impl Phase {
    const ALL: [Phase; 4] = [Phase::Free, Phase::PegMoving, Phase::Holding, Phase::InHole];

    fn of(cell: &Cell) -> Self {
        if cell.inserted_depth() > 0.0 {
            Phase::InHole
        } else if cell.gripper_touching() {
            Phase::Holding
        } else if cell.peg_moving() {
            Phase::PegMoving
        } else {
            Phase::Free
        }
    }

    fn name(self) -> &'static str {
        match self {
            Phase::Free => "free motion, peg at rest",
            Phase::PegMoving => "peg moving, gripper free",
            Phase::Holding => "gripper touching, tip outside",
            Phase::InHole => "tip in the hole",
        }
    }
}

/// The `peg run` mix: `episodes` episodes with each tip orientation.
fn requests(episodes: u32) -> Vec<EpisodeRequest> {
    [OrientationRequest::Right, OrientationRequest::Wrong]
        .into_iter()
        .enumerate()
        .flat_map(|(k, orientation)| {
            (0..episodes).map(move |i| EpisodeRequest {
                episode: k as u32 * episodes + i + 1,
                seed: FIRST_SEED + i,
                orientation,
                stop_on_success: true,
                record: false,
            })
        })
        .collect()
}

fn expert_factory(rig: &RigConfig) -> PolicyFactory {
    let expert = ScriptedExpert::new(ExpertGeometry::of_cell(&rig.cell), ExpertConfig::default());
    Box::new(move || Box::new(expert) as Box<dyn Policy + Send>)
}

/// Ticks, successes and wall time of one actor running the mix.
struct Run {
    ticks: u64,
    successes: u32,
    episodes: u32,
    wall: Duration,
}

/// Runs the mix on one actor with `cell`; `on_tick` sees the cell after every tick of an
/// episode, with the episode's id.
fn run_mix(episodes: u32, cell: &CellConfig, on_tick: impl FnMut(&Cell, Option<u32>)) -> Run {
    let rig = RigConfig { cell: cell.clone(), ..RigConfig::default() };
    let (mut ticks, mut successes, mut ended) = (0, 0, 0);
    let mut on_tick = on_tick;
    let start = Instant::now();
    run_episodes(
        &rig,
        expert_factory(&rig),
        requests(episodes),
        |outcome| {
            ticks += u64::from(outcome.end.tag.tick);
            successes += u32::from(outcome.success.succeeded());
            ended += 1;
        },
        |cell, report| on_tick(cell, report.tag.map(|t| t.episode)),
    )
    .expect("the scripted episodes run");
    Run { ticks, successes, episodes: ended, wall: start.elapsed() }
}

/// The processor's name as the kernel gives it, and how many cores this process may use: a
/// figure here means little without the machine it was measured on.
fn machine() -> String {
    let model = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|info| {
            info.lines()
                .find_map(|l| l.strip_prefix("model name").map(|m| m.trim_start_matches([' ', '\t', ':']).to_owned()))
        })
        .unwrap_or_else(|| "an unknown processor".into());
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    format!("{model}, {cores} cores")
}

/// Pins the calling thread to the lowest-numbered core it may run on, and returns that core.
fn pin_to_one_core() -> nix::Result<usize> {
    let this_thread = Pid::from_raw(0);
    let allowed = sched_getaffinity(this_thread)?;
    let core = (0..CpuSet::count()).find(|&c| allowed.is_set(c).unwrap_or(false)).ok_or(nix::Error::EINVAL)?;
    let mut only = CpuSet::new();
    only.set(core)?;
    sched_setaffinity(this_thread, &only)?;
    Ok(core)
}

/// The phase table, run on a thread of its own pinned to one core, so that the threads and
/// processes started after it stay free.
fn pinned_phase_table(episodes: u32, cell: &CellConfig) {
    std::thread::scope(|scope| {
        scope
            .spawn(|| {
                match pin_to_one_core() {
                    Ok(core) => println!("the actor is pinned to core {core}"),
                    Err(e) => {
                        println!("the actor could not be pinned to one core ({e}): it runs where the scheduler puts it")
                    }
                }
                phase_table(episodes, cell);
            })
            .join()
            .expect("the phase table's thread");
    });
}

fn phase_table(episodes: u32, cell: &CellConfig) {
    let mut ticks = [0u64; 4];
    let mut wall = [Duration::ZERO; 4];
    let mut last: Option<(Instant, Phase, Option<u32>)> = None;
    let run = run_mix(episodes, cell, |cell, episode| {
        let now = Instant::now();
        // The time from an episode's last tick to the next one's first holds a reset: no phase's.
        if let Some((began, phase, previous)) = last
            && previous.is_some()
            && previous == episode
        {
            let i = Phase::ALL.iter().position(|p| *p == phase).expect("a phase of ALL");
            ticks[i] += 1;
            wall[i] += now - began;
        }
        last = Some((now, Phase::of(cell), episode));
    });
    let counted: u64 = ticks.iter().sum();
    println!(
        "{} scripted episodes ({episodes} per orientation, one actor), {} inserted, {} ticks:",
        run.episodes, run.successes, run.ticks
    );
    println!(
        "  {:<31} {:>7} {:>7} {:>12} {:>11}",
        "phase at the tick's start", "ticks", "share", "ms per tick", "× real time"
    );
    for (i, phase) in Phase::ALL.iter().enumerate() {
        if ticks[i] == 0 {
            continue;
        }
        let per_tick = wall[i].as_secs_f64() / ticks[i] as f64;
        println!(
            "  {:<31} {:>7} {:>6.1}% {:>12.3} {:>11.1}",
            phase.name(),
            ticks[i],
            100.0 * ticks[i] as f64 / counted as f64,
            per_tick * 1e3,
            CONTROL_TICK / per_tick
        );
    }
    let wall = run.wall.as_secs_f64();
    println!(
        "  {:<31} {:>7} {:>7} {:>12.3} {:>11.1}",
        "whole episodes, resets included",
        run.ticks,
        "",
        wall / run.ticks as f64 * 1e3,
        run.ticks as f64 * CONTROL_TICK / wall
    );
}

/// Ticks per second of `threads` actor threads, each running the mix.
fn threads_ticks_per_second(threads: usize, episodes: u32, cell: &CellConfig) -> f64 {
    let start = Instant::now();
    let ticks: u64 = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..threads).map(|_| scope.spawn(|| run_mix(episodes, cell, |_, _| {}).ticks)).collect();
        handles.into_iter().map(|h| h.join().expect("an actor thread")).sum()
    });
    ticks as f64 / start.elapsed().as_secs_f64()
}

/// Ticks per second of `processes` copies of this benchmark, each one actor running the mix
/// with the cell configuration at `config` (the defaults if none).
fn processes_ticks_per_second(processes: usize, episodes: u32, config: Option<&str>) -> f64 {
    let exe = std::env::current_exe().expect("the benchmark's own path");
    let start = Instant::now();
    let children: Vec<_> = (0..processes)
        .map(|_| {
            Command::new(&exe)
                .args(["scale-worker", &episodes.to_string()])
                .args(config)
                .stdout(Stdio::piped())
                .spawn()
                .expect("the benchmark starts again")
        })
        .collect();
    let ticks: u64 = children
        .into_iter()
        .map(|child| {
            let out = child.wait_with_output().expect("a worker process");
            assert!(out.status.success(), "a worker process failed");
            String::from_utf8_lossy(&out.stdout).trim().parse::<u64>().expect("a worker prints its ticks")
        })
        .sum();
    ticks as f64 / start.elapsed().as_secs_f64()
}

/// Rounds of the scaling runs. The machine's speed drifts between runs, and a ratio of two
/// runs taken one after the other carries that drift, so the runs alternate and the medians
/// are given.
const SCALING_ROUNDS: usize = 3;

/// Environment ticks per second of one actor, two actor threads and two processes, in
/// alternating rounds, each round's figures and then the medians of the ratios to one actor.
fn scaling(episodes: u32, cell: &CellConfig, config_path: Option<&str>) {
    println!(
        "\nenvironment ticks per second, all actors together, {episodes} episodes per orientation each, {SCALING_ROUNDS} rounds:"
    );
    println!("  {:<7} {:>9} {:>22} {:>22}", "round", "1 actor", "2 threads, one process", "2 processes");
    let mut thread_ratios = Vec::with_capacity(SCALING_ROUNDS);
    let mut process_ratios = Vec::with_capacity(SCALING_ROUNDS);
    for round in 1..=SCALING_ROUNDS {
        let one = threads_ticks_per_second(1, episodes, cell);
        let threads = threads_ticks_per_second(2, episodes, cell);
        let processes = processes_ticks_per_second(2, episodes, config_path);
        thread_ratios.push(threads / one);
        process_ratios.push(processes / one);
        println!(
            "  {round:<7} {one:>9.0} {:>22} {:>22}",
            format!("{threads:.0} ({:.2}×)", threads / one),
            format!("{processes:.0} ({:.2}×)", processes / one)
        );
    }
    println!(
        "  {:<7} {:>9} {:>22} {:>22}",
        "median",
        "",
        format!("{:.2}×", median(thread_ratios)),
        format!("{:.2}×", median(process_ratios))
    );
}

fn main() {
    // Cargo passes `--bench`; the rest are ours.
    let args: Vec<String> = std::env::args().skip(1).filter(|a| !a.starts_with("--")).collect();
    let parse = |text: Option<&String>| match text.map(|t| t.parse::<u32>()) {
        None => 20,
        Some(Ok(n)) if n > 0 => n,
        Some(_) => {
            eprintln!("episodes: EPISODES must be a whole number ≥ 1");
            std::process::exit(2);
        }
    };
    let worker = args.first().map(String::as_str) == Some("scale-worker");
    let args = if worker { &args[1..] } else { &args[..] };
    let episodes = parse(args.first());
    let config_path = args.get(1).map(String::as_str);
    let cell = match config_path {
        None => CellConfig::default(),
        Some(path) => match CellConfig::from_file(std::path::Path::new(path)) {
            Ok(cell) => cell,
            Err(e) => {
                eprintln!("episodes: {e}");
                std::process::exit(2);
            }
        },
    };
    if worker {
        println!("{}", run_mix(episodes, &cell, |_, _| {}).ticks);
        return;
    }
    println!("machine: {}", machine());
    if let Some(path) = config_path {
        println!("cell configuration: {path}");
    }
    pinned_phase_table(episodes, &cell);

    scaling(episodes, &cell, config_path);
}
