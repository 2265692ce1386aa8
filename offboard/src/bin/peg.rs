//! `peg`: the command line of the cell.

use std::io::Write as _;
use std::net::{SocketAddr, TcpListener, ToSocketAddrs};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use clap::{Args, Parser, Subcommand, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};
use protocol::link::OrientationRequest;
use rt_controller::ControllerConfig;
use sim_target::CellConfig;

use offboard::Error;
use offboard::expert::{ExpertConfig, ExpertGeometry, ScriptedExpert};
use offboard::policy::{EpisodeRequest, Policy};
use offboard::remote::CellAddress;
use offboard::report::{self, EpisodeRecord, Summary};
use offboard::rig::{Clock, LinkKind, PolicyFactory, RigConfig, run_episodes};
use offboard::secure_link::LinkKey;
use offboard::viewer::RerunWriter;

/// `println!`, except that a reader gone from standard output (`peg values … | head`) ends the
/// program quietly, its work done, instead of panicking; any other failure to write is reported.
macro_rules! outln {
    ($($arg:tt)*) => { write_stdout(format_args!("{}\n", format_args!($($arg)*))) };
}

/// `print!`, as [`outln!`].
macro_rules! out {
    ($($arg:tt)*) => { write_stdout(format_args!($($arg)*)) };
}

fn write_stdout(text: std::fmt::Arguments) {
    let mut stdout = std::io::stdout().lock();
    match stdout.write_fmt(text).and_then(|()| stdout.flush()) {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => std::process::exit(0),
        Err(e) => {
            eprintln!("peg: standard output: {e}");
            std::process::exit(1);
        }
    }
}

/// mimalloc, not glibc's malloc: with a thread per cell, learner and reporter, glibc's per-thread
/// arenas fragmented under the cell's per-episode churn, and the soak benchmark (which runs on
/// this allocator too) saw resident memory creep up with the live heap flat.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

#[derive(Parser)]
#[command(name = "peg", version, about = "The under-actuated peg-insertion cell: run, record, replay")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run episodes of a policy against the simulated cell.
    Run(RunArgs),
    /// Train an agent on the simulated cell (SAC-X + RHPO, or the MPO baseline).
    Train(Box<TrainArgs>),
    /// Evaluate a trained agent: the policy's mean on the main task, with its flips.
    Eval(EvalArgs),
    /// Serve one cell (the simulated robot and its controller, in lockstep) to learners over
    /// the learner link, for `peg train --cells`; one learner at a time, until stopped.
    Cell(CellArgs),
    /// Write a new random pre-shared key for the learner link, for `peg cell --key` and
    /// `peg train --key` (readable by its owner alone; an existing file is never overwritten).
    Keygen {
        /// The key file to write.
        #[arg(long)]
        out: PathBuf,
    },
    /// Collect episodes of a noisy behaviour into a replay log, for `peg train --reload-replay`.
    Collect(CollectArgs),
    /// Draw a training run's figures: rewards.png and intentions.png from its metrics.csv,
    /// updates.png from its updates.csv.
    Plot {
        /// A `peg train` run directory.
        #[arg(long)]
        run: PathBuf,
    },
    /// Replay a recorded episode and check it is bit-identical.
    Replay {
        /// A file written by `peg run --record`.
        file: PathBuf,
    },
    /// Write a trained agent's policy alone to a policy file, for `peg eval --checkpoint`.
    Export {
        /// An agent checkpoint (`agent.ckpt` of a `peg train` run).
        #[arg(long)]
        checkpoint: PathBuf,
        /// The policy file to write.
        #[arg(long)]
        out: PathBuf,
    },
    /// Value a replay log's transitions with a checkpoint's critic, to a CSV file, and summarise
    /// them by how many steps were left before each episode's end.
    Values {
        /// An agent checkpoint (`agent.ckpt` of a `peg train` run).
        #[arg(long)]
        checkpoint: PathBuf,
        /// A replay log: a run's `replay.log`, or one that `peg collect` wrote.
        #[arg(long)]
        replay: PathBuf,
        /// Leave out the log's first N transitions (say, the data a run reloaded).
        #[arg(long, default_value_t = 0)]
        skip: usize,
        /// The CSV file to write.
        #[arg(long)]
        out: PathBuf,
    },
    /// The controller's configuration: write the defaults, or check a file.
    Config {
        /// Print every key with its default value (TOML, for `--config`).
        #[arg(long, conflicts_with = "check", required_unless_present = "check")]
        default: bool,
        /// Read and validate this file, and print the configuration it gives.
        #[arg(long)]
        check: Option<PathBuf>,
    },
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum PolicyKind {
    /// The scripted expert.
    Scripted,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum CollectPolicy {
    /// The scripted expert, with Gaussian noise on its actions.
    Expert,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Orientation {
    Random,
    Right,
    Wrong,
}

impl From<Orientation> for OrientationRequest {
    fn from(o: Orientation) -> Self {
        match o {
            Orientation::Random => OrientationRequest::Random,
            Orientation::Right => OrientationRequest::Right,
            Orientation::Wrong => OrientationRequest::Wrong,
        }
    }
}

/// How episodes are set up: shared by `run`, `train` and `eval`. (`--episodes` and `--out` are
/// each command's own: their defaults differ.)
#[derive(Args)]
struct EpisodeArgs {
    /// Seed of the first episode; episode i uses seed + i.
    #[arg(long, default_value_t = 1)]
    seed: u32,
    /// Initial tip orientation.
    #[arg(long, value_enum, default_value = "random")]
    orientation: Orientation,
    #[command(flatten)]
    rig: RigArgs,
}

impl EpisodeArgs {
    fn rig(&self) -> Result<RigConfig, Error> {
        self.rig.rig()
    }
}

/// The cell and its controller: shared by every command that runs one.
#[derive(Args)]
struct RigArgs {
    /// Ticks per episode, 20 per second (default: the configuration's, 600).
    #[arg(long)]
    episode_ticks: Option<u32>,
    /// Controller configuration (TOML: limits, thresholds, deadlines; `peg config --default`
    /// writes the defaults), validated before anything moves.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Simulated cell configuration (TOML: physics, layout, the arm's drives and compliance,
    /// gripper, sensor, peg; missing keys take their defaults), validated before anything moves.
    #[arg(long)]
    cell_config: Option<PathBuf>,
}

impl RigArgs {
    /// The cell, controller and link: the cell from `--cell-config` and the controller from
    /// `--config` (or their defaults), with `--episode-ticks` in place of its episode length.
    fn rig(&self) -> Result<RigConfig, Error> {
        let mut rig = RigConfig {
            controller: ControllerConfig::from_file_or_default(self.config.as_deref())?,
            ..RigConfig::default()
        };
        if let Some(path) = &self.cell_config {
            rig.cell = CellConfig::from_file(path)?;
        }
        if let Some(ticks) = self.episode_ticks {
            if ticks == 0 {
                return Err(Error::Usage("--episode-ticks must be at least 1".into()));
            }
            rig.controller.episode_ticks = ticks;
        }
        Ok(rig)
    }
}

#[derive(Args)]
struct RunArgs {
    /// Which policy drives the robot.
    #[arg(long, value_enum, default_value = "scripted")]
    policy: PolicyKind,
    /// Number of episodes.
    #[arg(long, default_value_t = 10)]
    episodes: u32,
    #[command(flatten)]
    episode: EpisodeArgs,
    /// 20 Hz on the wall clock (deadlines and watchdog live) instead of lockstep.
    #[arg(long)]
    realtime: bool,
    /// Learner-link transport.
    #[arg(long, value_enum, default_value = "inproc")]
    link: LinkKind,
    /// Output directory for episodes.jsonl and summary.json.
    #[arg(long, default_value = "runs/latest")]
    out: PathBuf,
    /// Record every tick of every episode into OUT/recordings/ for `peg replay`.
    #[arg(long)]
    record: bool,
    /// Write PNG frames of the cell into this directory.
    #[arg(long)]
    frames: Option<PathBuf>,
    /// Ticks between frames.
    #[arg(long, default_value_t = 10)]
    frame_every: u32,
    /// Record every episode in 3-D for the Rerun viewer, into this `.rrd` file.
    #[arg(long, value_name = "FILE.rrd")]
    rerun: Option<PathBuf>,
    /// Run every episode to its full length instead of stopping at success.
    #[arg(long)]
    full_episodes: bool,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Algo {
    /// SAC-X with an RHPO policy on the seven tasks.
    SacxRhpo,
    /// Single-task MPO on the shaped reward.
    Mpo,
}

#[derive(Args)]
struct TrainArgs {
    /// Which agent.
    #[arg(long, value_enum, default_value = "sacx-rhpo")]
    algo: Algo,
    /// Local actor threads, each with its own cell and controller (default: 1, or 0 with
    /// remote cells).
    #[arg(long)]
    actors: Option<usize>,
    /// Remote cells served by `peg cell`, HOST:PORT,HOST:PORT,…, each driven by an actor of
    /// its own beside the local ones.
    #[arg(long, conflicts_with = "cells_file")]
    cells: Option<String>,
    /// A file of remote cells' addresses, one HOST:PORT per line (`#` starts a comment line).
    #[arg(long)]
    cells_file: Option<PathBuf>,
    /// Seconds an actor waits for its lost remote cell to come back before the run stops.
    #[arg(long, default_value_t = 60.0)]
    reconnect_for: f64,
    /// The remote cells' pre-shared key file (`peg keygen`); needed for any cell not on this
    /// machine.
    #[arg(long)]
    key: Option<PathBuf>,
    /// Episodes in the whole run (a resumed run counts those done before).
    #[arg(long, default_value_t = 100)]
    episodes: u32,
    /// Run directory: agent.ckpt, state.json, replay.log, metrics.csv.
    #[arg(long, default_value = "runs/train")]
    out: PathBuf,
    /// Continue the run in --out from its last checkpoint, with all of its replay.
    #[arg(long)]
    resume: bool,
    #[command(flatten)]
    episode: EpisodeArgs,
    /// Learner updates per environment step (actors wait for the learner to keep it).
    #[arg(long, default_value_t = 0.05)]
    updates_per_step: f64,
    /// The share of each batch's segments drawn to end on a terminal step (a wrench stop),
    /// in [0, 1]; 0 (the default, the paper's) draws every segment alike. Give it again with
    /// --resume.
    #[arg(long, default_value_t = 0.0)]
    terminal_share: f64,
    /// Episodes between checkpoints.
    #[arg(long, default_value_t = 10)]
    checkpoint_every: u32,
    /// Updates between rows of OUT/updates.csv (losses, temperatures, KLs, multipliers).
    #[arg(long, default_value_t = 10)]
    update_metrics_every: u64,
    /// Scripted-expert episodes put into replay before learning.
    #[arg(long, default_value_t = 0)]
    seed_expert_episodes: u32,
    /// Standard deviation of the seeding expert's Gaussian noise, in the action box [-1, 1].
    #[arg(long, default_value_t = 0.02)]
    expert_noise: f32,
    /// Start from the replay of an earlier run directory ("reloaded data"); repeat it to start
    /// from several, read in the order given. MPO learns from their shaped reward.
    #[arg(long)]
    reload_replay: Vec<PathBuf>,
    /// Transitions in replay before updates start (default: the learner's, 2000).
    #[arg(long)]
    min_replay: Option<usize>,
    /// Transitions replay holds, the oldest dropped first (default: the learner's, 1,000,000
    /// per task). `OUT/replay.log` stays within twice this many (about 815 bytes each here).
    /// A resumed run keeps the capacity it was started with.
    #[arg(long)]
    replay_capacity: Option<usize>,
    /// Replay segments per batch (default: the learner's, 128 of 4 steps).
    #[arg(long)]
    batch_segments: Option<usize>,
    /// Steps per replay segment, the horizon over which Retrace carries a reward back in one
    /// update (default: the learner's, 4). At most an episode's ticks. A resumed run keeps the
    /// length it was started with.
    #[arg(long)]
    segment_length: Option<usize>,
    /// Learner updates between target-network updates (default 25, for both algorithms; the
    /// paper's are 500 for SAC-X + RHPO and 200 for MPO). A resumed run keeps the period it was
    /// started with.
    #[arg(long)]
    target_period: Option<u64>,
    /// Bound on the standard deviations' KL per action dimension and update, ε_Σ (default 5e-4;
    /// the paper's is 1e-5). A resumed run keeps the bound it was started with.
    #[arg(long)]
    epsilon_std: Option<f64>,
    /// Starting multiplier on the standard deviations' KL (default 100; MPO's reference
    /// implementation starts at 1,000). A resumed run keeps its multipliers.
    #[arg(long)]
    initial_alpha_std: Option<f64>,
    /// Score each step's replayed action in the E-step beside the policy's own samples, so the
    /// policy is fitted towards replayed actions (an expert's, in reloaded data) that the critic
    /// values above them (a deviation from MPO, off by default). A resumed run keeps the
    /// setting it was started with.
    #[arg(long)]
    e_step_taken_action: bool,
}

#[derive(Args)]
struct CellArgs {
    /// Address to listen on, HOST:PORT (port 0: any free port; the address taken is printed).
    /// Any address but a loopback one needs --key.
    #[arg(long)]
    listen: String,
    /// Pre-shared key file (`peg keygen`): every learner must complete a Noise handshake with
    /// it, and every message is encrypted and authenticated.
    #[arg(long)]
    key: Option<PathBuf>,
    #[command(flatten)]
    rig: RigArgs,
}

#[derive(Args)]
struct CollectArgs {
    /// Which behaviour acts.
    #[arg(long, value_enum, default_value = "expert")]
    policy: CollectPolicy,
    /// Standard deviation of the Gaussian noise on each action, in the action box [-1, 1].
    #[arg(long, default_value_t = 0.02)]
    noise: f32,
    /// Number of episodes.
    #[arg(long, default_value_t = 100)]
    episodes: u32,
    #[command(flatten)]
    episode: EpisodeArgs,
    /// Output directory for replay.log, episodes.jsonl and summary.json (must not hold a
    /// replay.log).
    #[arg(long, default_value = "runs/collect")]
    out: PathBuf,
}

#[derive(Args)]
struct EvalArgs {
    /// An agent checkpoint (`agent.ckpt` of a `peg train` run), or a policy file from
    /// `peg export`.
    #[arg(long)]
    checkpoint: PathBuf,
    /// Number of episodes.
    #[arg(long, default_value_t = 10)]
    episodes: u32,
    #[command(flatten)]
    episode: EpisodeArgs,
    /// Output directory for episodes.jsonl, summary.json and flips.json.
    #[arg(long, default_value = "runs/eval")]
    out: PathBuf,
    /// Also record every episode in 3-D for the Rerun viewer, into this `.rrd` file.
    #[arg(long, value_name = "FILE.rrd")]
    rerun: Option<PathBuf>,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Run(args) => run(args),
        Command::Train(args) => train(*args),
        Command::Eval(args) => eval(args),
        Command::Cell(args) => cell(args),
        Command::Keygen { out } => LinkKey::generate(&out).map(|_| outln!("wrote {}", out.display())),
        Command::Collect(args) => collect(args),
        Command::Plot { run } => offboard::plots::plot_run(&run).map(|paths| {
            for p in paths {
                outln!("{}", p.display());
            }
        }),
        Command::Replay { file } => offboard::recording::replay(&file).map(|report| {
            outln!("{report}");
        }),
        Command::Export { checkpoint, out } => offboard::checkpoint::export_policy(&checkpoint, &out).map(|policy| {
            let size = std::fs::metadata(&out).map(|m| m.len()).unwrap_or(0);
            outln!("wrote {} ({size} bytes; the policy after {} updates)", out.display(), policy.updates);
        }),
        Command::Values { checkpoint, replay, skip, out } => {
            offboard::values::critic_values(&checkpoint, &replay, skip, &out).map(|summary| {
                out!("{summary}");
                outln!("wrote {}", out.display());
            })
        }
        Command::Config { default: _, check } => config(check),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("peg: {e}");
            ExitCode::FAILURE
        }
    }
}

fn run(args: RunArgs) -> Result<(), Error> {
    if args.episodes == 0 {
        return Err(Error::Usage("--episodes must be at least 1".into()));
    }
    if args.frame_every == 0 {
        return Err(Error::Usage("--frame-every must be at least 1".into()));
    }
    let config = RigConfig {
        link: args.link,
        clock: if args.realtime { Clock::Realtime } else { Clock::Lockstep },
        ..args.episode.rig()?
    };
    if args.realtime && args.frames.is_some() {
        return Err(Error::Usage("--frames draws lockstep runs only".into()));
    }
    let requests: Vec<EpisodeRequest> = (0..args.episodes)
        .map(|i| EpisodeRequest {
            episode: i + 1,
            seed: args.episode.seed.wrapping_add(i),
            orientation: args.episode.orientation.into(),
            stop_on_success: !args.full_episodes,
            record: args.record || args.rerun.is_some(),
        })
        .collect();
    let geometry = ExpertGeometry::of_cell(&config.cell);
    let make_policy: PolicyFactory = match args.policy {
        PolicyKind::Scripted => {
            Box::new(move || Box::new(ScriptedExpert::new(geometry, ExpertConfig::default())) as Box<dyn Policy + Send>)
        }
    };
    let bar = ProgressBar::new(u64::from(args.episodes));
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} episodes  {elapsed_precise} (eta {eta})  {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let records = Arc::new(Mutex::new(Vec::new()));
    let started = Instant::now();
    let recordings = args.out.join("recordings");
    let mut frames = args.frames.as_ref().map(|dir| offboard::frames::FrameWriter::new(dir.clone(), args.frame_every));
    let record_dir = args.record.then_some(recordings.clone());
    let mut rerun = args.rerun.as_deref().map(|path| RerunWriter::create(path, &config.cell)).transpose()?;
    let mut rerun_sink = rerun.as_mut();
    let sink = records.clone();
    let progress = bar.clone();
    let rig_config = config.clone();
    let timing = run_episodes(
        &config,
        make_policy,
        requests,
        move |outcome| {
            let record = EpisodeRecord::of(outcome);
            progress.println(record.line());
            if let Some(writer) = rerun_sink.as_mut() {
                writer.add(outcome);
            }
            if let Some(dir) = &record_dir
                && let Err(e) = offboard::recording::save(dir, &rig_config, outcome)
            {
                progress.println(format!("peg: could not save the recording: {e}"));
            }
            let mut all = sink.lock().unwrap_or_else(|e| e.into_inner());
            all.push(record);
            let successes = all.iter().filter(|r| r.success).count();
            progress.set_message(format!("{successes}/{} succeeded", all.len()));
            progress.inc(1);
        },
        |cell, tick| {
            if let Some(f) = frames.as_mut() {
                f.tick(cell, tick);
            }
        },
    )?;
    bar.finish_and_clear();
    let records = records.lock().unwrap_or_else(|e| e.into_inner()).clone();
    let summary = Summary::of(&records, started.elapsed().as_secs_f64());
    report::write(&args.out, &records, &summary)?;
    if let Some(writer) = rerun {
        let path = writer.path().to_owned();
        writer.finish()?;
        outln!("wrote {}", path.display());
    }
    outln!("{}", summary.table());
    if let Some(t) = timing {
        outln!(
            "  real time: {} ticks, {} overruns; after the deadline, woke p50 {} / p99 {} / max {} µs, \
             done p50 {} / p99 {} / max {} µs",
            t.ticks,
            t.overruns,
            t.lateness_us.p50,
            t.lateness_us.p99,
            t.lateness_us.max,
            t.completion_us.p50,
            t.completion_us.p99,
            t.completion_us.max
        );
    }
    outln!("wrote {}", args.out.join("summary.json").display());
    Ok(())
}

/// Prints the defaults, or the configuration `check` gives once validated.
fn config(check: Option<PathBuf>) -> Result<(), Error> {
    let config = ControllerConfig::from_file_or_default(check.as_deref())?;
    out!("{}", config.to_toml());
    Ok(())
}

fn train(args: TrainArgs) -> Result<(), Error> {
    use offboard::train::{Algorithm, TrainConfig};
    let algorithm = match args.algo {
        Algo::SacxRhpo => Algorithm::SacxRhpo,
        Algo::Mpo => Algorithm::Mpo,
    };
    let mut config = TrainConfig::new(algorithm, args.episodes, args.out);
    config.cells = match (&args.cells, &args.cells_file) {
        (Some(list), _) => CellAddress::parse_list(list)?,
        (None, Some(file)) => CellAddress::read_list(file)?,
        (None, None) => Vec::new(),
    };
    config.actors = args.actors.unwrap_or(if config.cells.is_empty() { 1 } else { 0 });
    config.reconnect_for = seconds("--reconnect-for", args.reconnect_for)?;
    config.key = args.key.as_deref().map(LinkKey::read).transpose()?;
    config.resume = args.resume;
    config.seed = args.episode.seed;
    config.orientation = args.episode.orientation.into();
    config.rig = args.episode.rig()?;
    config.updates_per_step = args.updates_per_step;
    config.terminal_share = args.terminal_share;
    config.checkpoint_every = args.checkpoint_every;
    config.update_metrics_every = args.update_metrics_every;
    config.seed_expert_episodes = args.seed_expert_episodes;
    config.expert_noise = args.expert_noise;
    config.reload_replay = args.reload_replay;
    if let Some(n) = args.min_replay {
        config.learner.min_replay = n;
    }
    if let Some(n) = args.batch_segments {
        config.learner.batch_segments = n;
    }
    if let Some(n) = args.segment_length {
        config.learner.segment_length = n;
    }
    if let Some(n) = args.replay_capacity {
        config.learner.replay_capacity = n;
    }
    if let Some(n) = args.target_period {
        if n == 0 {
            return Err(Error::Usage("--target-period must be at least 1".into()));
        }
        config.learner.target_period = n;
    }
    if let Some(bound) = args.epsilon_std {
        config.learner.epsilon_std = bound;
    }
    if let Some(alpha) = args.initial_alpha_std {
        config.learner.initial_alpha_std = alpha;
    }
    config.learner.e_step_taken_action = args.e_step_taken_action;
    let bar = ProgressBar::new(u64::from(args.episodes));
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} episodes {elapsed_precise} (eta {eta}) {msg}")
            .map_err(|e| Error::Usage(e.to_string()))?,
    );
    let mut successes = 0u32;
    let summary = offboard::train::train(&config, |m| {
        successes += u32::from(m.success);
        bar.set_position(u64::from(m.episode));
        bar.set_message(format!("{} updates, {} in replay, {successes} successes", m.updates, m.replay));
    })?;
    bar.finish();
    // The figures are a convenience: a run without them is still whole (`peg plot` redraws them).
    if let Err(e) = offboard::plots::plot_run(&config.out) {
        eprintln!("peg: no plots: {e}");
    }
    outln!(
        "trained {} episodes: {} updates, {} transitions in replay; run in {}",
        summary.episodes,
        summary.updates,
        summary.replay,
        config.out.display()
    );
    Ok(())
}

/// A duration in seconds from the command line: finite and not negative.
fn seconds(option: &str, value: f64) -> Result<Duration, Error> {
    Duration::try_from_secs_f64(value)
        .map_err(|_| Error::Usage(format!("{option} must be a number of seconds ≥ 0, not {value}")))
}

fn cell(args: CellArgs) -> Result<(), Error> {
    let config = args.rig.rig()?;
    let key = args.key.as_deref().map(LinkKey::read).transpose()?;
    let cannot =
        |e: std::io::Error| Error::Usage(format!("cannot listen on {:?}: {e} (expected HOST:PORT)", args.listen));
    let addresses: Vec<SocketAddr> = args.listen.to_socket_addrs().map_err(cannot)?.collect();
    if key.is_none() && addresses.iter().any(|a| !a.ip().is_loopback()) {
        return Err(Error::Usage(format!(
            "--listen {}: the learner link would leave this machine unencrypted; give --key FILE (`peg keygen --out \
             FILE` writes one), or listen on a loopback address",
            args.listen
        )));
    }
    let listener = TcpListener::bind(&addresses[..]).map_err(cannot)?;
    let bound = listener.local_addr()?;
    // The first line of standard output says where the cell is, for launchers to read.
    outln!("listening on {bound}");
    offboard::remote::serve(&config, &listener, key.as_ref(), |line| eprintln!("peg cell {bound}: {line}"))
}

fn collect(args: CollectArgs) -> Result<(), Error> {
    let CollectPolicy::Expert = args.policy;
    let config = offboard::collect::CollectConfig {
        rig: args.episode.rig()?,
        episodes: args.episodes,
        seed: args.episode.seed,
        orientation: args.episode.orientation.into(),
        noise: args.noise,
        out: args.out,
    };
    let bar = ProgressBar::new(u64::from(args.episodes));
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} episodes  {elapsed_precise} (eta {eta})  {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let mut successes = 0u32;
    let summary = offboard::collect::collect(&config, |record| {
        successes += u32::from(record.success);
        bar.inc(1);
        bar.set_message(format!("{successes} successes"));
    })?;
    bar.finish();
    out!("{}", summary.table());
    outln!("wrote {}", config.out.join("replay.log").display());
    Ok(())
}

fn eval(args: EvalArgs) -> Result<(), Error> {
    let config = offboard::evaluate::EvalConfig {
        checkpoint: args.checkpoint,
        episodes: args.episodes,
        orientation: args.episode.orientation.into(),
        seed: args.episode.seed,
        out: args.out,
        rig: args.episode.rig()?,
        rerun: args.rerun,
    };
    let bar = ProgressBar::new(u64::from(args.episodes));
    let progress = bar.clone();
    let evaluation = offboard::evaluate::evaluate(&config, move |record| {
        progress.println(record.line());
        progress.inc(1);
    })?;
    bar.finish_and_clear();
    outln!("{}", evaluation.summary.table());
    outln!(
        "  flips by drop             {:>10}\n  flips by poke             {:>10}",
        evaluation.flips.drops,
        evaluation.flips.pokes
    );
    if let Some(path) = &config.rerun {
        outln!("wrote {}", path.display());
    }
    Ok(())
}
