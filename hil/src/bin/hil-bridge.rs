//! `hil-bridge`: a CAN-over-UDP gateway between a SocketCAN interface and a robot elsewhere.

use std::net::SocketAddr;
use std::path::PathBuf;

use clap::Parser;

/// Forwards every frame between a SocketCAN interface and a UDP peer, until SIGTERM or SIGINT.
#[derive(Parser)]
#[command(name = "hil-bridge", version)]
struct Cli {
    /// SocketCAN interface.
    #[arg(long, default_value = "vcan0")]
    iface: String,
    /// The robot's CAN-over-UDP address.
    #[arg(long)]
    udp: SocketAddr,
    /// Log the CAN side in candump format.
    #[arg(long)]
    candump: Option<PathBuf>,
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let stop = hil::processes::stop_requested();
    let result = hil::processes::run_bridge(&cli.iface, cli.udp, cli.candump.as_deref(), stop).map(|s| {
        eprintln!("hil-bridge: {} frames to UDP, {} frames to {}; {}", s.to_udp, s.to_can, cli.iface, s.realtime);
    });
    hil::cli::finish("hil-bridge", result)
}
