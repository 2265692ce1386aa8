//! `hil-policy`: the scripted expert as a learner process on the controller's TCP link, with
//! the learner-link faults (late actions, a learner that dies).

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use clap::{Parser, ValueEnum};
use hil::processes::LearnerFaults;
use protocol::link::OrientationRequest;
use rt_controller::ControllerConfig;

#[derive(Clone, Copy, ValueEnum)]
enum Orientation {
    Random,
    Right,
    Wrong,
}

/// Runs scripted episodes through a controller; prints one JSON line per episode.
#[derive(Parser)]
#[command(name = "hil-policy", version)]
struct Cli {
    /// The controller's learner address.
    #[arg(long, default_value = "127.0.0.1:7420")]
    connect: SocketAddr,
    /// Episodes to run.
    #[arg(long, default_value_t = 1)]
    episodes: u32,
    /// Seed of the first episode; episode i uses seed + i.
    #[arg(long, default_value_t = 1000)]
    seed: u32,
    /// Initial tip orientation.
    #[arg(long, value_enum, default_value = "right")]
    orientation: Orientation,
    /// Fault: from this tick of each episode, actions are late.
    #[arg(long)]
    late_from: Option<u32>,
    /// Fault: every n-th tick from --late-from is late.
    #[arg(long, default_value_t = 1)]
    late_every: u32,
    /// Fault: how late, ms.
    #[arg(long, default_value_t = 60)]
    late_by_ms: u64,
    /// Fault: exit without a word at this tick of the first episode.
    #[arg(long)]
    die_at: Option<u32>,
    /// The controller configuration this learner is built for (TOML; default: the defaults):
    /// the controller refuses a learner built for another.
    #[arg(long)]
    config: Option<PathBuf>,
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let orientation = match cli.orientation {
        Orientation::Random => OrientationRequest::Random,
        Orientation::Right => OrientationRequest::Right,
        Orientation::Wrong => OrientationRequest::Wrong,
    };
    let faults = LearnerFaults {
        late_from: cli.late_from,
        late_every: cli.late_every.max(1),
        late_by: Duration::from_millis(cli.late_by_ms),
        die_at: cli.die_at,
    };
    let result =
        ControllerConfig::from_file_or_default(cli.config.as_deref()).map_err(hil::Error::from).and_then(|config| {
            hil::processes::run_policy(cli.connect, &config, cli.episodes, cli.seed, orientation, faults)
        });
    hil::cli::finish("hil-policy", result)
}
