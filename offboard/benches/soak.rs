//! Soak: many lockstep episodes in one process, on cells (each with its own controller) in
//! threads of their own, scripted-expert and random episodes alternating, to show that nothing
//! accumulates across episodes.
//!
//! ```sh
//! cargo bench -p offboard --bench soak -- [EPISODES] [CSV] [CELLS] [WINDOW]   # 10000 soak.csv 2 100
//! ```
//!
//! Every WINDOW episodes it samples the process's resident memory, open file descriptors and
//! threads, and the window's tick statistics. The episodes cycle through the same WINDOW seeds
//! (even ones scripted, odd ones random, seeded by their seed), so every window replays the same
//! episodes: its ticks, end reasons, successes, controller counters and a hash of every
//! observation must come out the same in the last window as in the first, if resets leave
//! nothing behind, and the same on every cell. Memory, descriptors and threads must stay within
//! 5 % of the first window's. Memory is counted twice: the resident set the kernel reports (and
//! its anonymous and file-backed parts), and the bytes live on the heap (counted by this
//! benchmark's allocator, which wraps mimalloc as `peg` does; reported but not judged), which
//! tells a leak (live bytes grow) from the allocator keeping pages it has freed (only the
//! resident set grows).
//! Wall time per tick is reported beside them, not compared (the machine is shared).

use std::alloc::{GlobalAlloc, Layout};
use std::collections::hash_map::DefaultHasher;
use std::fmt::Write as _;
use std::hash::Hasher;
use std::io::Write as _;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use offboard::expert::{ExpertConfig, ExpertGeometry, ScriptedExpert};
use offboard::features::{FeatureFrame, from_box};
use offboard::policy::{EpisodeOutcome, EpisodeRequest, Policy};
use offboard::rig::{PolicyFactory, RigConfig, run_episodes};
use protocol::link::{Action, EndReason, EpisodeStart, ObservationMsg, OrientationRequest};
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};

/// Episodes per window by default: one sample, and the seeds every window repeats.
const WINDOW: u32 = 100;
/// The first seed of the cycle.
const FIRST_SEED: u32 = 70_000;
/// Allowed drift of memory, descriptors and threads.
const TOLERANCE: f64 = 0.05;

/// `peg`'s allocator (mimalloc), counting the bytes live on the heap.
struct Counting;

static LIVE_BYTES: AtomicUsize = AtomicUsize::new(0);

// SAFETY: every call goes to mimalloc unchanged; the counter only observes sizes.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        // SAFETY: the caller's layout, passed on.
        let p = unsafe { mimalloc::MiMalloc.alloc(layout) };
        if !p.is_null() {
            LIVE_BYTES.fetch_add(layout.size(), Ordering::Relaxed);
        }
        p
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from `alloc` or `realloc` above with this layout.
        unsafe { mimalloc::MiMalloc.dealloc(ptr, layout) };
        LIVE_BYTES.fetch_sub(layout.size(), Ordering::Relaxed);
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        // SAFETY: the caller's block and sizes, passed on.
        let p = unsafe { mimalloc::MiMalloc.realloc(ptr, layout, new_size) };
        if !p.is_null() {
            LIVE_BYTES.fetch_add(new_size, Ordering::Relaxed);
            LIVE_BYTES.fetch_sub(layout.size(), Ordering::Relaxed);
        }
        p
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// The scripted expert on even seeds, uniform random actions on odd ones.
struct Alternating {
    expert: ScriptedExpert,
    frame: FeatureFrame,
    random: Option<SmallRng>,
}

impl Policy for Alternating {
    fn begin_episode(&mut self, start: &EpisodeStart) {
        self.expert.begin_episode(start);
        self.random = (start.seed % 2 == 1).then(|| SmallRng::seed_from_u64(u64::from(start.seed)));
    }

    fn act(&mut self, obs: &ObservationMsg) -> Option<Action> {
        match self.random.as_mut() {
            Some(rng) => {
                let action: Vec<f32> = (0..5).map(|_| rng.random_range(-1.0..=1.0)).collect();
                Some(from_box(&action, self.frame.limits()))
            }
            None => self.expert.act(obs),
        }
    }
}

/// What one window of episodes did.
#[derive(Debug, Default, Clone, PartialEq)]
struct Window {
    ticks: u64,
    successes: u32,
    full_length: u32,
    wrench_stops: u32,
    other_ends: u32,
    actions_missed: u64,
    qp_fallbacks: u64,
    output_clamps: u64,
    bus_stale_ticks: u64,
    /// Every observation the learner received, and each episode's end, hashed in order.
    fingerprint: u64,
}

impl Window {
    fn add(&mut self, outcome: &EpisodeOutcome) {
        let counters = outcome.end.counters;
        self.ticks += u64::from(outcome.end.tag.tick);
        self.successes += u32::from(outcome.success.succeeded_at.is_some());
        match outcome.end.reason {
            EndReason::Steps => self.full_length += 1,
            EndReason::WrenchLimit => self.wrench_stops += 1,
            _ => self.other_ends += 1,
        }
        self.actions_missed += u64::from(counters.actions_missed);
        self.qp_fallbacks += u64::from(counters.qp_fallbacks);
        self.output_clamps += u64::from(counters.output_clamps);
        self.bus_stale_ticks += u64::from(counters.bus_stale_ticks);
    }
}

/// Resident memory (KiB: all, anonymous, file-backed), open descriptors and threads of this
/// process.
fn process_sample() -> ([u64; 3], usize, u64) {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    let field = |name: &str| -> u64 {
        status
            .lines()
            .find_map(|l| l.strip_prefix(name))
            .and_then(|v| v.split_whitespace().next())
            .and_then(|v| v.parse().ok())
            .unwrap_or(0)
    };
    let fds = std::fs::read_dir("/proc/self/fd").map(|d| d.count()).unwrap_or(0);
    ([field("VmRSS:"), field("RssAnon:"), field("RssFile:")], fds, field("Threads:"))
}

/// One CSV row per window.
struct Row {
    cell: usize,
    episodes: u32,
    seconds: f64,
    rss_kib: u64,
    rss_anon_kib: u64,
    rss_file_kib: u64,
    heap_kib: u64,
    fds: usize,
    threads: u64,
    us_per_tick: f64,
    window: Window,
}

const HEADER: &str = "cell,episodes,seconds,rss_kib,rss_anon_kib,rss_file_kib,heap_kib,fds,threads,us_per_tick,ticks,successes,full_length,wrench_stops,\
                      other_ends,actions_missed,qp_fallbacks,output_clamps,bus_stale_ticks,fingerprint";

impl Row {
    fn csv(&self) -> String {
        let w = &self.window;
        format!(
            "{},{},{:.1},{},{},{},{},{},{},{:.1},{},{},{},{},{},{},{},{},{},{:016x}",
            self.cell,
            self.episodes,
            self.seconds,
            self.rss_kib,
            self.rss_anon_kib,
            self.rss_file_kib,
            self.heap_kib,
            self.fds,
            self.threads,
            self.us_per_tick,
            w.ticks,
            w.successes,
            w.full_length,
            w.wrench_stops,
            w.other_ends,
            w.actions_missed,
            w.qp_fallbacks,
            w.output_clamps,
            w.bus_stale_ticks,
            w.fingerprint
        )
    }
}

/// Whether the process's last sample stayed within the tolerance of its first, and every
/// cell's last window equal to its first and to the other cells' (the same seeds), as lines
/// for the summary.
fn verdict(rows: &[Row]) -> (bool, String) {
    let mut text = String::new();
    // A cell's last sample may come after its threads have ended: compare the windows before.
    let total = rows.iter().map(|r| r.episodes).max().unwrap_or(0);
    let running: Vec<&Row> = rows.iter().filter(|r| r.episodes < total).collect();
    let (Some(first), Some(last)) = (running.first(), running.last()) else {
        return (false, "fewer than two windows per cell: nothing to compare\n".into());
    };
    let mut all = true;
    let resources = [
        ("resident memory (KiB)", first.rss_kib as f64, last.rss_kib as f64),
        ("open file descriptors", first.fds as f64, last.fds as f64),
        ("threads", first.threads as f64, last.threads as f64),
    ];
    for (name, a, b) in resources {
        let change = (b - a) / a.max(1.0);
        let flat = change.abs() <= TOLERANCE;
        all &= flat;
        let _ =
            writeln!(text, "{name}: {a} -> {b} ({:+.1} %): {}", 100.0 * change, if flat { "flat" } else { "NOT flat" });
    }
    // A sample catches the other cells part way through recording an episode, which moves the
    // live heap by a few hundred KiB: its range says more than its ends, and it is not judged.
    let heap = running.iter().map(|r| r.heap_kib);
    let (low, high) = (heap.clone().min().unwrap_or(0), heap.max().unwrap_or(0));
    let _ = writeln!(
        text,
        "live heap (KiB): {} -> {}, {low} to {high} over the samples (not judged)",
        first.heap_kib, last.heap_kib
    );
    let cells = rows.iter().map(|r| r.cell).max().unwrap_or(0) + 1;
    for cell in 0..cells {
        let mine: Vec<&Row> = rows.iter().filter(|r| r.cell == cell).collect();
        let (Some(a), Some(b)) = (mine.first(), mine.last()) else { continue };
        let same = a.window == b.window && a.window == first.window;
        all &= same;
        let _ = writeln!(
            text,
            "cell {cell}: window statistics at episode {} against episode {} (ticks, ends, successes, counters, \
             observation hash): {}; wall time per tick {:.1} -> {:.1} µs (not compared)",
            b.episodes,
            a.episodes,
            if same { "the same" } else { "DIFFERENT" },
            a.us_per_tick,
            b.us_per_tick
        );
    }
    (all, text)
}

/// Runs `episodes` episodes on cell `cell` (its own rig and controller), writing a row to
/// `rows` and `csv` every window; an error if the rig stopped.
fn soak_cell(
    cell: usize,
    episodes: u32,
    window_size: u32,
    started: Instant,
    rows: &Mutex<Vec<Row>>,
    csv: &Mutex<std::fs::File>,
) -> Result<(), String> {
    let config = RigConfig::default();
    let geometry = ExpertGeometry::of_cell(&config.cell);
    let frame = FeatureFrame::of_rig(&config);
    let make_policy: PolicyFactory = Box::new(move || {
        Box::new(Alternating { expert: ScriptedExpert::new(geometry, ExpertConfig::default()), frame, random: None })
            as Box<dyn Policy + Send>
    });
    let requests = (0..episodes)
        .map(|i| EpisodeRequest {
            episode: i + 1,
            seed: FIRST_SEED + i % window_size,
            orientation: OrientationRequest::Random,
            stop_on_success: false,
            record: true,
        })
        .collect();
    let (mut window, mut window_hash) = (Window::default(), DefaultHasher::new());
    let (mut window_started, mut done) = (Instant::now(), 0u32);
    run_episodes(
        &config,
        make_policy,
        requests,
        |outcome| {
            window.add(outcome);
            done += 1;
            for step in &outcome.steps {
                // The state alone: its tag names the episode, which differs from window to window.
                window_hash.write(&postcard::to_stdvec(&step.observation.observation).unwrap_or_default());
            }
            window_hash.write_u32(outcome.end.tag.tick);
            window_hash.write(format!("{:?}", outcome.end.reason).as_bytes());
            if done.is_multiple_of(window_size) {
                let mut finished = std::mem::take(&mut window);
                finished.fingerprint = std::mem::take(&mut window_hash).finish();
                let ([rss_kib, rss_anon_kib, rss_file_kib], fds, threads) = process_sample();
                let elapsed = window_started.elapsed().as_secs_f64();
                window_started = Instant::now();
                let row = Row {
                    cell,
                    episodes: done,
                    seconds: started.elapsed().as_secs_f64(),
                    rss_kib,
                    rss_anon_kib,
                    rss_file_kib,
                    heap_kib: (LIVE_BYTES.load(Ordering::Relaxed) / 1024) as u64,
                    fds,
                    threads,
                    us_per_tick: 1e6 * elapsed / finished.ticks.max(1) as f64,
                    window: finished,
                };
                if let Ok(mut csv) = csv.lock() {
                    let _ = writeln!(csv, "{}", row.csv());
                }
                eprintln!("{}", row.csv());
                if let Ok(mut rows) = rows.lock() {
                    rows.push(row);
                }
            }
        },
        |_, _| {},
    )
    .map(|_| ())
    .map_err(|e| format!("cell {cell}: the run stopped: {e}"))
}

/// A positional argument, or its default; exits with a usage error if it does not parse.
fn argument<T: std::str::FromStr>(args: &[String], index: usize, name: &str, default: T) -> T {
    match args.get(index).map(|a| a.parse()) {
        None => default,
        Some(Ok(value)) => value,
        Some(Err(_)) => {
            eprintln!("soak: {name} must be a whole number (usage: soak [EPISODES] [CSV] [CELLS] [WINDOW])");
            std::process::exit(2);
        }
    }
}

fn main() {
    // `cargo bench` passes `--bench`; the rest are ours.
    let args: Vec<String> = std::env::args().skip(1).filter(|a| !a.starts_with("--")).collect();
    let episodes: u32 = argument(&args, 0, "EPISODES", 10_000);
    let path = args.get(1).cloned().unwrap_or_else(|| "soak.csv".into());
    let cells: u32 = argument(&args, 2, "CELLS", 2);
    let window: u32 = argument(&args, 3, "WINDOW", WINDOW);
    if cells == 0 || window == 0 || !episodes.is_multiple_of(cells * window) || episodes / cells < 2 * window {
        eprintln!("soak: EPISODES must be a multiple of WINDOW × CELLS, at least two windows per cell");
        std::process::exit(2);
    }
    let csv = match std::fs::File::create(&path) {
        Ok(mut f) => {
            let _ = writeln!(f, "{HEADER}");
            Mutex::new(f)
        }
        Err(e) => {
            eprintln!("soak: {path}: {e}");
            std::process::exit(2);
        }
    };
    let (started, rows) = (Instant::now(), Mutex::new(Vec::new()));
    let results: Vec<Result<(), String>> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..cells as usize)
            .map(|cell| {
                let (rows, csv) = (&rows, &csv);
                scope.spawn(move || soak_cell(cell, episodes / cells, window, started, rows, csv))
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap_or_else(|_| Err("a cell's thread panicked".into()))).collect()
    });
    for e in results.iter().filter_map(|r| r.as_ref().err()) {
        eprintln!("soak: {e}");
    }
    let rows = rows.into_inner().unwrap_or_default();
    let (flat, text) = verdict(&rows);
    println!(
        "soak: {episodes} episodes on {cells} cells in {:.0} s, samples in {path}",
        started.elapsed().as_secs_f64()
    );
    print!("{text}");
    if !flat || results.iter().any(Result::is_err) {
        std::process::exit(1);
    }
}
