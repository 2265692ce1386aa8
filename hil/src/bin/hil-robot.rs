//! `hil-robot`: the simulated cell's CAN nodes on a bus, stepping the physics in real time.

use std::path::PathBuf;

use clap::Parser;

/// The simulated robot on a CAN bus, in real time, until SIGTERM or SIGINT.
#[derive(Parser)]
#[command(name = "hil-robot", version)]
struct Cli {
    #[command(flatten)]
    bus: hil::cli::BusArgs,
    /// Log every frame in candump format.
    #[arg(long)]
    candump: Option<PathBuf>,
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let stop = hil::processes::stop_requested();
    let result = hil::processes::run_robot(&cli.bus.spec(), cli.candump.as_deref(), stop).map(|stats| {
        eprintln!(
            "hil-robot: {} physics steps, {} SYNCs answered, physics at most {} steps behind the wall clock, \
             {} SYNC timeouts",
            stats.steps, stats.syncs, stats.max_lag_steps, stats.sync_timeouts
        );
    });
    hil::cli::finish("hil-robot", result)
}
