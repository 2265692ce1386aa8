//! `hil-controller`: the 20 Hz controller on a CAN bus, serving learners over TCP, with faults
//! injected between the bus and the controller.

use std::net::SocketAddr;
use std::path::PathBuf;

use clap::Parser;
use hil::faults::FaultPlan;
use hil::processes::ControllerOptions;
use protocol::can::Node;
use rt_controller::ControllerConfig;
use rt_controller::runner::RunnerConfig;

/// The real-time controller on a CAN bus; exits after serving its learners.
#[derive(Parser)]
#[command(name = "hil-controller", version)]
struct Cli {
    #[command(flatten)]
    bus: hil::cli::BusArgs,
    /// Where learners connect (port 0: any; the address is printed).
    #[arg(long, default_value = "127.0.0.1:7420")]
    listen: SocketAddr,
    /// Learner connections to serve, one after another.
    #[arg(long, default_value_t = 1)]
    learners: u32,
    /// One JSON line per tick.
    #[arg(long)]
    tick_log: Option<PathBuf>,
    /// Log the bus in candump format.
    #[arg(long)]
    candump: Option<PathBuf>,
    /// Controller configuration (TOML: limits, thresholds, deadlines; `peg config --default`
    /// writes the defaults), validated before anything moves.
    #[arg(long)]
    config: Option<PathBuf>,
    /// How long after SYNC the nodes' state may take, ms (default: the configuration's, 10).
    #[arg(long)]
    state_window_ms: Option<u64>,
    /// How long after SYNC the learner's action may take, ms (default: the configuration's,
    /// 40): more than the state window, and short enough of the period to leave the tick its
    /// work.
    #[arg(long)]
    action_deadline_ms: Option<u64>,
    /// Fault: drop each received frame with this probability.
    #[arg(long, default_value_t = 0.0)]
    drop: f64,
    /// Fault: hold every received frame back this many ticks.
    #[arg(long, default_value_t = 0)]
    delay_ticks: u32,
    /// Fault: flip one bit of a received frame with this probability.
    #[arg(long, default_value_t = 0.0)]
    corrupt: f64,
    /// Fault: swap a received frame with the next with this probability.
    #[arg(long, default_value_t = 0.0)]
    reorder: f64,
    /// Fault: deliver a received frame twice with this probability.
    #[arg(long, default_value_t = 0.0)]
    duplicate: f64,
    /// Fault: this node (CAN node id) falls silent.
    #[arg(long, value_parser = parse_node)]
    silent_node: Option<Node>,
    /// Fault: frames at the highest-priority ids injected per tick.
    #[arg(long, default_value_t = 0)]
    flood: u32,
    /// The faults start this many ticks into each episode.
    #[arg(long, default_value_t = 0)]
    fault_after: u64,
    /// Seed of the faults' random stream.
    #[arg(long, default_value_t = 1)]
    fault_seed: u64,
}

fn parse_node(text: &str) -> Result<Node, String> {
    let id: u8 = text.parse().map_err(|_| format!("{text:?} is not a node id (1–127)"))?;
    Node::from_id(id).ok_or_else(|| format!("no node has id {id}"))
}

fn probability(name: &str, p: f64) -> Result<f64, hil::Error> {
    if (0.0..=1.0).contains(&p) {
        Ok(p)
    } else {
        Err(hil::Error::Process(format!("--{name} must be a probability in [0, 1], not {p}")))
    }
}

/// The controller's configuration: the file's (or the defaults), with the two windows given
/// on the command line in its place; validated as a whole.
fn controller_config(cli: &Cli) -> Result<ControllerConfig, hil::Error> {
    let mut config = ControllerConfig::from_file_or_default(cli.config.as_deref())?;
    if let Some(ms) = cli.state_window_ms {
        config.deadlines.state_window = ms as f64 * 1e-3;
    }
    if let Some(ms) = cli.action_deadline_ms {
        config.deadlines.action_deadline = ms as f64 * 1e-3;
    }
    config.validate()?;
    Ok(config)
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let result = (|| {
        let faults = FaultPlan {
            drop: probability("drop", cli.drop)?,
            delay_ticks: cli.delay_ticks,
            corrupt: probability("corrupt", cli.corrupt)?,
            reorder: probability("reorder", cli.reorder)?,
            duplicate: probability("duplicate", cli.duplicate)?,
            silent: cli.silent_node,
            flood_per_tick: cli.flood,
        };
        let options = ControllerOptions {
            listen: cli.listen,
            learners: cli.learners,
            faults,
            fault_after_ticks: cli.fault_after,
            fault_seed: cli.fault_seed,
            tick_log: cli.tick_log.clone(),
            candump: cli.candump.clone(),
            controller: controller_config(&cli)?,
            runner: RunnerConfig::default(),
        };
        let summary = hil::processes::run_controller(&cli.bus.spec(), &options)?;
        println!("summary {}", serde_json::to_string(&summary).map_err(std::io::Error::from)?);
        eprintln!("hil-controller: {}", summary.realtime);
        Ok(())
    })();
    hil::cli::finish("hil-controller", result)
}
