//! `peg`: the command line of the cell.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::{Arc, Mutex};
use std::time::Instant;

use clap::{Args, Parser, Subcommand, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};
use protocol::link::OrientationRequest;

use offboard::Error;
use offboard::expert::{ExpertConfig, ExpertGeometry, ScriptedExpert};
use offboard::policy::{EpisodeRequest, Policy};
use offboard::report::{self, EpisodeRecord, Summary};
use offboard::rig::{Clock, LinkKind, PolicyFactory, RigConfig, run_episodes};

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
    /// Replay a recorded episode and check it is bit-identical.
    Replay {
        /// A file written by `peg run --record`.
        file: PathBuf,
    },
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum PolicyKind {
    /// The scripted expert.
    Scripted,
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

#[derive(Args)]
struct RunArgs {
    /// Which policy drives the robot.
    #[arg(long, value_enum, default_value = "scripted")]
    policy: PolicyKind,
    /// Number of episodes.
    #[arg(long, default_value_t = 10)]
    episodes: u32,
    /// Seed of the first episode; episode i uses seed + i.
    #[arg(long, default_value_t = 1)]
    seed: u32,
    /// Initial tip orientation.
    #[arg(long, value_enum, default_value = "random")]
    orientation: Orientation,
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
    /// Run every episode to its full length instead of stopping at success.
    #[arg(long)]
    full_episodes: bool,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Run(args) => run(args),
        Command::Replay { file } => offboard::recording::replay(&file).map(|report| {
            println!("{report}");
        }),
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
        ..RigConfig::default()
    };
    if args.realtime && args.frames.is_some() {
        return Err(Error::Usage("--frames draws lockstep runs only".into()));
    }
    let requests: Vec<EpisodeRequest> = (0..args.episodes)
        .map(|i| EpisodeRequest {
            episode: i + 1,
            seed: args.seed.wrapping_add(i),
            orientation: args.orientation.into(),
            stop_on_success: !args.full_episodes,
            record: args.record,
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
    println!("{}", summary.table());
    if let Some(t) = timing {
        println!(
            "  real time: {} ticks, {} overruns, wake-up lateness p50 {} µs, p99 {} µs, max {} µs",
            t.ticks, t.overruns, t.lateness_p50_us, t.lateness_p99_us, t.lateness_max_us
        );
    }
    println!("wrote {}", args.out.join("summary.json").display());
    Ok(())
}
