//! `hil-suite`: the HIL cases over a CAN bus, each with its asserted reaction.

use std::net::SocketAddr;
use std::path::PathBuf;

use clap::Parser;
use hil::suite::{SuiteOptions, Topology};

/// Runs every HIL case; exits with failure unless all pass.
#[derive(Parser)]
#[command(name = "hil-suite", version)]
struct Cli {
    /// SocketCAN interface; created (vcan) over netlink if it does not exist.
    #[arg(long, default_value = "vcan0")]
    iface: String,
    /// The robot runs elsewhere at this CAN-over-UDP address; a bridge puts it on the interface.
    #[arg(long)]
    robot_udp: Option<SocketAddr>,
    /// No CAN: controller and robot speak CAN over UDP directly (a dry run, not a HIL result).
    #[arg(long, conflicts_with = "robot_udp")]
    udp: bool,
    /// Per-case logs.
    #[arg(long, default_value = "hil-out")]
    out: PathBuf,
    /// Run only the cases whose name contains this.
    #[arg(long)]
    only: Option<String>,
    /// Controller configuration (TOML) for every controller of the suite; checked before any
    /// case starts.
    #[arg(long)]
    config: Option<PathBuf>,
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let result = (|| -> Result<bool, hil::Error> {
        if let Some(path) = &cli.config {
            rt_controller::ControllerConfig::from_file(path)?;
        }
        let topology = match (cli.udp, cli.robot_udp) {
            (true, _) => Topology::Udp,
            (false, robot) => {
                hil::transport::ensure_vcan(&cli.iface)?;
                match robot {
                    Some(robot) => Topology::Bridged { iface: cli.iface.clone(), robot },
                    None => Topology::Native { iface: cli.iface.clone() },
                }
            }
        };
        let exe = std::env::current_exe()?;
        let bin_dir = exe.parent().map(PathBuf::from).unwrap_or_default();
        let emulated = std::env::var_os("HIL_EMULATED").is_some();
        let options = SuiteOptions {
            topology,
            bin_dir,
            out: cli.out.clone(),
            only: cli.only.clone(),
            emulated,
            config: cli.config.clone(),
        };
        Ok(hil::suite::run(&options).iter().all(|r| r.passed))
    })();
    match result {
        Ok(true) => std::process::ExitCode::SUCCESS,
        Ok(false) => std::process::ExitCode::FAILURE,
        Err(e) => {
            eprintln!("hil-suite: {e}");
            println!("HIL-SUMMARY 0/0 ({e})");
            std::process::ExitCode::FAILURE
        }
    }
}
