//! What the HIL binaries run, each a process of its own as on a real cell:
//!
//! - [`run_robot`] (`hil-robot`): the sim target's CAN nodes, stepping the cell on the wall clock;
//! - [`run_controller`] (`hil-controller`): the 20 Hz runner on the bus, with faults injected
//!   between bus and controller, serving learners on TCP;
//! - [`run_policy`] (`hil-policy`): the scripted expert on the learner link, optionally late or
//!   dying mid-episode (the learner-link faults);
//! - [`run_bridge`] (`hil-bridge`): a CAN-over-UDP gateway between a SocketCAN interface and a
//!   robot process elsewhere (the VM runner's host).
//!
//! Processes stop cleanly on SIGTERM or SIGINT ([`stop_requested`]), flushing their logs.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use protocol::bus::CanBus;
use protocol::can::RawFrame;
use protocol::link::{Action, EpisodeStart, ObservationMsg, OrientationRequest};
use rt_controller::link::{TcpControllerEnd, TcpLearnerEnd};
use rt_controller::runner::{Percentiles, Runner, RunnerConfig, TickReport, request_realtime};
use rt_controller::{Controller, ControllerConfig, RobotModel};
use serde::{Deserialize, Serialize};
use sim_target::nodes::{CellNodes, RealtimeStats};
use sim_target::{Cell, CellConfig};

use offboard::expert::{ExpertConfig, ExpertGeometry, ScriptedExpert};
use offboard::policy::{EpisodeRequest, LearnerSession, Policy};
use offboard::report::reason_name;
use offboard::rewards::TaskGeometry;

use crate::Error;
use crate::candump::{CandumpWriter, Tapped};
use crate::faults::{FaultInjector, FaultPlan, FaultStats, Faulty};
use crate::transport::{SocketCanBus, UdpCanBus};

static STOP: AtomicBool = AtomicBool::new(false);

extern "C" fn on_stop_signal(_: libc::c_int) {
    STOP.store(true, Ordering::Relaxed);
}

/// Installs SIGTERM and SIGINT handlers that ask the process to stop; returns the flag.
pub fn stop_requested() -> &'static AtomicBool {
    let handler = on_stop_signal as extern "C" fn(libc::c_int) as libc::sighandler_t;
    // Safety: the handler only stores to an atomic, which is async-signal-safe.
    unsafe {
        libc::signal(libc::SIGTERM, handler);
        libc::signal(libc::SIGINT, handler);
    }
    &STOP
}

/// Which bus a process speaks.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum BusSpec {
    /// A SocketCAN interface (vcan0, can0).
    SocketCan(String),
    /// CAN over UDP: bind here, talk to the peer (or to whoever sends first).
    Udp {
        /// Local address.
        bind: SocketAddr,
        /// Remote address, if known.
        peer: Option<SocketAddr>,
    },
}

impl BusSpec {
    /// The interface name candump logs carry.
    pub fn interface(&self) -> &str {
        match self {
            Self::SocketCan(name) => name,
            Self::Udp { .. } => "udpcan0",
        }
    }
}

/// An open bus of either kind.
pub enum AnyBus {
    /// SocketCAN.
    SocketCan(SocketCanBus),
    /// CAN over UDP.
    Udp(UdpCanBus),
}

impl AnyBus {
    /// Opens `spec`; for UDP, returns the bound address too (useful with port 0).
    pub fn open(spec: &BusSpec) -> Result<(Self, Option<SocketAddr>), Error> {
        match spec {
            BusSpec::SocketCan(name) => Ok((Self::SocketCan(SocketCanBus::open(name)?), None)),
            BusSpec::Udp { bind, peer } => {
                let socket = std::net::UdpSocket::bind(bind)?;
                let local = socket.local_addr()?;
                Ok((Self::Udp(UdpCanBus::new(socket, *peer)?), Some(local)))
            }
        }
    }
}

impl CanBus for AnyBus {
    type Error = Error;

    fn send(&mut self, frame: &RawFrame) -> Result<(), Error> {
        match self {
            Self::SocketCan(b) => b.send(frame),
            Self::Udp(b) => b.send(frame),
        }
    }

    fn try_recv(&mut self) -> Result<Option<RawFrame>, Error> {
        match self {
            Self::SocketCan(b) => b.try_recv(),
            Self::Udp(b) => b.try_recv(),
        }
    }
}

/// A candump log file for `interface`, or a sink that keeps nothing.
pub fn candump_log(path: Option<&Path>, interface: &str) -> Result<CandumpWriter<Box<dyn Write>>, Error> {
    let sink: Box<dyn Write> = match path {
        Some(p) => Box::new(BufWriter::new(File::create(p)?)),
        None => Box::new(std::io::sink()),
    };
    Ok(CandumpWriter::new(sink, interface))
}

/// `hil-robot`: the cell's nodes on `bus` in real time until `stop`. Prints its address first
/// when it listens on UDP, so a parent can connect.
pub fn run_robot(spec: &BusSpec, candump: Option<&Path>, stop: &AtomicBool) -> Result<RealtimeStats, Error> {
    let (bus, local) = AnyBus::open(spec)?;
    if let Some(addr) = local {
        println!("listening {addr}");
        std::io::stdout().flush()?;
    }
    let mut bus = Tapped::new(bus, candump_log(candump, spec.interface())?);
    let mut nodes = CellNodes::new(Cell::new(CellConfig::default())?);
    let stats = nodes.run_realtime(&mut bus, stop, Duration::from_millis(200))?;
    bus.finish()?;
    Ok(stats)
}

/// Options of `hil-controller`.
#[derive(Debug, Clone)]
pub struct ControllerOptions {
    /// Where learners connect.
    pub listen: SocketAddr,
    /// Learner connections to serve, one after the other, before exiting.
    pub learners: u32,
    /// Faults between bus and controller.
    pub faults: FaultPlan,
    /// The faults start this many ticks into each episode.
    pub fault_after_ticks: u64,
    /// Seed of the faults' random stream.
    pub fault_seed: u64,
    /// One JSON line per tick ([`TickRecord`]).
    pub tick_log: Option<PathBuf>,
    /// The bus in candump format.
    pub candump: Option<PathBuf>,
    /// The controller's configuration (its deadlines time the runner).
    pub controller: ControllerConfig,
    /// The runner's own settings.
    pub runner: RunnerConfig,
}

/// One tick as `hil-controller` logs it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TickRecord {
    /// Bus tick.
    pub bus_tick: u32,
    /// The episode's tick (none while idle).
    pub episode_tick: Option<u32>,
    /// Why zero velocity was held, if it was.
    pub hold: Option<String>,
    /// The episode's end, on its last tick ("learner_lost" when the learner vanished).
    pub end: Option<String>,
    /// Largest commanded joint speed, rad/s.
    pub max_joint_speed: f64,
    /// Whether the faults were active.
    pub fault_active: bool,
    /// The injector's counters so far.
    pub faults: FaultStats,
    /// Distinct state frames of this tick handed to the controller by the time it decided.
    pub state_frames_delivered: usize,
    /// Frames the controller could not decode, so far.
    pub decode_errors: u64,
    /// Actions that came late or for another tick, so far.
    pub stale_actions: u64,
    /// How long after its deadline the controller woke for this tick, µs.
    pub woke_late_us: u32,
    /// How long after its deadline the controller's work for this tick ended, µs.
    pub done_late_us: u32,
}

/// What `hil-controller` prints when it exits.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ControllerSummary {
    /// Ticks run.
    pub ticks: u64,
    /// Ticks whose work overran the next deadline.
    pub overruns: u64,
    /// How late the loop woke after each deadline, µs.
    pub lateness_us: Percentiles,
    /// How long after its deadline each tick's work ended, µs.
    pub completion_us: Percentiles,
    /// The bus tick whose work ended latest.
    pub slowest_bus_tick: u32,
    /// Episodes abandoned because their learner vanished.
    pub learners_lost: u32,
    /// SCHED_FIFO and mlockall, as granted.
    pub realtime: String,
}

fn tick_record(report: &TickReport, injector: &FaultInjector, end: Option<String>) -> TickRecord {
    let out = &report.output;
    TickRecord {
        bus_tick: report.bus_tick,
        episode_tick: report.tag.map(|t| t.tick),
        hold: out.hold.map(|h| format!("{h:?}")),
        end: end.or_else(|| out.end.map(|e| reason_name(e.reason))),
        max_joint_speed: out.joint_velocity.iter().fold(0.0, |m: f64, v| m.max(v.abs())),
        fault_active: injector.active(),
        faults: injector.stats(),
        state_frames_delivered: injector.state_frames_delivered(),
        decode_errors: report.stats.bus_decode_errors,
        stale_actions: report.stats.stale_actions,
        woke_late_us: report.woke_late_us,
        done_late_us: report.done_late_us,
    }
}

/// `hil-controller`: the 20 Hz runner on `spec`, serving `options.learners` learners in turn.
/// Prints `listening ADDR` once the learner port is open and returns the run's summary.
pub fn run_controller(spec: &BusSpec, options: &ControllerOptions) -> Result<ControllerSummary, Error> {
    // This link is not encrypted: it must not leave the machine (`peg cell --key` is the one
    // that may).
    if !options.listen.ip().is_loopback() {
        return Err(Error::Process(format!(
            "--listen {}: the learner link is unencrypted here and may listen on a loopback address only",
            options.listen
        )));
    }
    let (bus, _) = AnyBus::open(spec)?;
    let listener = TcpListener::bind(options.listen)?;
    println!("listening {}", listener.local_addr()?);
    std::io::stdout().flush()?;
    let injector =
        FaultInjector::new(options.faults, options.fault_seed).arm_after_reset(options.fault_after_ticks).shared();
    let tapped = Tapped::new(bus, candump_log(options.candump.as_deref(), spec.interface())?);
    let mut bus = Faulty::new(injector.clone(), tapped);
    let mut tick_log: Box<dyn Write> = match &options.tick_log {
        Some(p) => Box::new(BufWriter::new(File::create(p)?)),
        None => Box::new(std::io::sink()),
    };
    let mut log_tick = |record: TickRecord| -> Result<(), Error> {
        serde_json::to_writer(&mut tick_log, &record).map_err(std::io::Error::from)?;
        tick_log.write_all(b"\n")?;
        Ok(())
    };
    let config = options.controller.clone();
    let period = Duration::from_secs_f64(config.tick_period);
    let controller = Controller::new(config, RobotModel::sawyer_2f85()?)?;
    let realtime = request_realtime(40).to_string();
    let mut runner: Option<Runner<TcpControllerEnd>> = None;
    let mut controller = Some(controller);
    let mut learners_lost = 0;
    for _ in 0..options.learners {
        let end = TcpControllerEnd::new(listener.accept()?.0)?;
        let runner = match runner.as_mut() {
            Some(r) => {
                r.reconnect(end);
                r
            }
            None => runner.insert(Runner::new(
                controller.take().ok_or_else(|| Error::Process("controller already taken".into()))?,
                end,
                options.runner.clone(),
            )),
        };
        let mut log_error = None;
        let result = runner.run_realtime(&mut bus, period, |report| {
            let record = tick_record(report, &injector.borrow(), None);
            if let Err(e) = log_tick(record) {
                log_error.get_or_insert(e);
            }
            true
        });
        if let Some(e) = log_error {
            return Err(e);
        }
        match result {
            Err(rt_controller::Error::LinkClosed) => {
                if let Some(report) = runner.abandon_episode(&mut bus)? {
                    learners_lost += 1;
                    log_tick(tick_record(&report, &injector.borrow(), Some("learner_lost".into())))?;
                }
            }
            Err(e) => return Err(e.into()),
            Ok(_) => {}
        }
    }
    tick_log.flush()?;
    bus.into_inner().finish()?;
    let timing = runner.map(|r| r.timing_report()).unwrap_or_default();
    Ok(ControllerSummary {
        ticks: timing.ticks,
        overruns: timing.overruns,
        lateness_us: timing.lateness_us,
        completion_us: timing.completion_us,
        slowest_bus_tick: timing.slowest_bus_tick,
        learners_lost,
        realtime,
    })
}

/// Learner-link faults a policy process can commit.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LearnerFaults {
    /// From this tick of each episode, some actions are sent late.
    pub late_from: Option<u32>,
    /// Every n-th tick from `late_from` is late (1: every tick).
    pub late_every: u32,
    /// How late.
    pub late_by: Duration,
    /// At this tick of the first episode the process exits without a word (the learner dies).
    pub die_at: Option<u32>,
}

/// How one episode went, as `hil-policy` prints it (one JSON line per episode).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PolicyReport {
    /// Episode id.
    pub episode: u32,
    /// Reset seed.
    pub seed: u32,
    /// Insert held for 20 ticks.
    pub success: bool,
    /// The end reason the controller reported.
    pub end_reason: String,
    /// The tick it ended at.
    pub end_tick: u32,
    /// Ticks the controller held for a missing action.
    pub actions_missed: u32,
    /// Actions the controller dropped as late.
    pub actions_stale: u32,
}

/// The scripted expert with learner-link faults.
struct FaultyLearner {
    expert: ScriptedExpert,
    faults: LearnerFaults,
    first_episode: bool,
}

impl Policy for FaultyLearner {
    fn begin_episode(&mut self, start: &EpisodeStart) {
        self.expert.begin_episode(start);
    }

    fn act(&mut self, obs: &ObservationMsg) -> Option<Action> {
        let tick = obs.tag.tick;
        if self.first_episode && self.faults.die_at == Some(tick) {
            println!("dying at tick {tick}");
            let _ = std::io::stdout().flush();
            // The learner process dies: the OS closes its end of the link.
            std::process::exit(0);
        }
        let action = self.expert.act(obs);
        if let Some(from) = self.faults.late_from
            && tick >= from
            && (tick - from).is_multiple_of(self.faults.late_every.max(1))
        {
            std::thread::sleep(self.faults.late_by);
        }
        action
    }

    fn reorientations(&self) -> u32 {
        self.expert.reorientations()
    }
}

/// `hil-policy`: connects to a controller configured as `config` and runs `episodes` scripted
/// episodes from `seed`, printing a [`PolicyReport`] line for each.
pub fn run_policy(
    controller: SocketAddr,
    config: &ControllerConfig,
    episodes: u32,
    seed: u32,
    orientation: OrientationRequest,
    faults: LearnerFaults,
) -> Result<Vec<PolicyReport>, Error> {
    let cell = CellConfig::default();
    let link = TcpLearnerEnd::new(TcpStream::connect(controller)?)?;
    let mut session =
        LearnerSession::connect(link, TaskGeometry::of_cell(&cell), config.digest(), Duration::from_secs(30))?;
    let expert = ScriptedExpert::new(ExpertGeometry::of_cell(&cell), ExpertConfig::default());
    let mut policy = FaultyLearner { expert, faults, first_episode: true };
    let mut reports = Vec::new();
    for i in 0..episodes {
        let request = EpisodeRequest {
            episode: i + 1,
            seed: seed.wrapping_add(i),
            orientation,
            stop_on_success: true,
            record: false,
        };
        let outcome = session.run_episode(&mut policy, &request)?;
        policy.first_episode = false;
        let report = PolicyReport {
            episode: request.episode,
            seed: request.seed,
            success: outcome.success.succeeded(),
            end_reason: reason_name(outcome.end.reason),
            end_tick: outcome.end.tag.tick,
            actions_missed: outcome.end.counters.actions_missed,
            actions_stale: outcome.end.counters.actions_stale,
        };
        println!("{}", serde_json::to_string(&report).map_err(std::io::Error::from)?);
        std::io::stdout().flush()?;
        reports.push(report);
    }
    Ok(reports)
}

/// What the bridge forwarded.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct BridgeStats {
    /// SCHED_FIFO and mlockall, as granted.
    pub realtime: String,
    /// Frames from the CAN interface to UDP.
    pub to_udp: u64,
    /// Frames from UDP to the CAN interface.
    pub to_can: u64,
}

/// `hil-bridge`: forwards every frame between the SocketCAN interface and the UDP peer until
/// `stop`, logging the CAN side in candump format.
pub fn run_bridge(
    interface: &str,
    peer: SocketAddr,
    candump: Option<&Path>,
    stop: &AtomicBool,
) -> Result<BridgeStats, Error> {
    let can = SocketCanBus::open(interface)?;
    let udp = UdpCanBus::new(std::net::UdpSocket::bind(("0.0.0.0", 0))?, Some(peer))?;
    let mut fds = [
        libc::pollfd { fd: can.raw_fd(), events: libc::POLLIN, revents: 0 },
        libc::pollfd { fd: udp.raw_fd(), events: libc::POLLIN, revents: 0 },
    ];
    let mut can = Tapped::new(can, candump_log(candump, interface)?);
    let mut udp = udp;
    // The bridge stands in for the bus itself, which never waits for a CPU: ahead of the
    // controller (40) and of the learners, so their work does not hold the nodes' frames back.
    let mut stats = BridgeStats { realtime: request_realtime(45).to_string(), ..BridgeStats::default() };
    // An empty datagram tells the robot where to answer before the first SYNC.
    udp.announce()?;
    while !stop.load(Ordering::Relaxed) {
        // Safety: `fds` is a valid array of two pollfd for the call's duration.
        let ready = unsafe { libc::poll(fds.as_mut_ptr(), fds.len() as libc::nfds_t, 100) };
        if ready < 0 {
            let e = std::io::Error::last_os_error();
            if e.kind() == std::io::ErrorKind::Interrupted {
                continue;
            }
            return Err(e.into());
        }
        while let Some(frame) = can.try_recv()? {
            udp.send(&frame)?;
            stats.to_udp += 1;
        }
        udp.flush()?;
        while let Some(frame) = udp.try_recv()? {
            // A full vcan queue drops the frame, as a congested bus would.
            if can.send(&frame).is_ok() {
                stats.to_can += 1;
            }
        }
    }
    can.finish()?;
    Ok(stats)
}
