//! Wiring the cell together: the sim target's CAN nodes and the controller on a robot bus, the
//! controller and a policy on the learner link.
//!
//! - Lockstep (default): one thread steps controller and cell in turn on an in-process bus; the
//!   controller waits for each action, so a run is reproducible bit for bit from its seeds.
//! - Real time: the cell, the controller (20 Hz, absolute deadlines, watchdog live) and the
//!   policy run in their own threads on the wall clock; the bus is a pair of channels.
//!
//! The policy always runs in its own thread behind the learner link (in-process channel, or TCP
//! on the loopback interface), exactly as a remote learner would.

use std::net::{TcpListener, TcpStream};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, Sender, channel};
use std::thread;
use std::time::Duration;

use protocol::bus::{CanBus, InProcessBus, Side};
use protocol::can::RawFrame;
use rt_controller::link::{ControllerEnd, LearnerEnd, TcpControllerEnd, TcpLearnerEnd, in_process};
use rt_controller::runner::{Runner, RunnerConfig, TickReport, TimingReport, request_realtime};
use rt_controller::{Controller, ControllerConfig, RobotModel};
use sim_target::nodes::CellNodes;
use sim_target::{Cell, CellConfig};

use crate::Error;
use crate::policy::{EpisodeOutcome, EpisodeRequest, LearnerSession, Policy};
use crate::rewards::TaskGeometry;

/// Which transport carries the learner link.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum LinkKind {
    /// In-process channels.
    #[default]
    Inproc,
    /// TCP on the loopback interface.
    Tcp,
}

/// How a run keeps time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Clock {
    /// The cell advances only when the controller has ticked.
    #[default]
    Lockstep,
    /// 20 Hz on the wall clock.
    Realtime,
}

/// Everything a run needs.
#[derive(Debug, Clone)]
pub struct RigConfig {
    /// The controller.
    pub controller: ControllerConfig,
    /// The cell.
    pub cell: CellConfig,
    /// The controller's runner.
    pub runner: RunnerConfig,
    /// Learner-link transport.
    pub link: LinkKind,
    /// Lockstep or real time.
    pub clock: Clock,
    /// Lockstep: how long the controller waits for a policy's action before holding.
    pub lockstep_action_timeout: Duration,
}

impl Default for RigConfig {
    fn default() -> Self {
        Self {
            controller: ControllerConfig::default(),
            cell: CellConfig::default(),
            runner: RunnerConfig::default(),
            link: LinkKind::Inproc,
            clock: Clock::Lockstep,
            lockstep_action_timeout: Duration::from_secs(5),
        }
    }
}

/// Robot bus endpoint over channels, for the threads of a real-time run.
pub struct ChannelBus {
    tx: Sender<RawFrame>,
    rx: Receiver<RawFrame>,
}

/// A connected pair of channel bus endpoints: (controller, robot).
pub fn channel_bus() -> (ChannelBus, ChannelBus) {
    let (to_robot, from_controller) = channel();
    let (to_controller, from_robot) = channel();
    (ChannelBus { tx: to_robot, rx: from_robot }, ChannelBus { tx: to_controller, rx: from_controller })
}

impl CanBus for ChannelBus {
    type Error = Error;

    fn send(&mut self, frame: &RawFrame) -> Result<(), Error> {
        self.tx.send(*frame).map_err(|_| Error::Link("robot bus closed".into()))
    }

    fn try_recv(&mut self) -> Result<Option<RawFrame>, Error> {
        match self.rx.try_recv() {
            Ok(f) => Ok(Some(f)),
            Err(std::sync::mpsc::TryRecvError::Empty) => Ok(None),
            Err(std::sync::mpsc::TryRecvError::Disconnected) => Err(Error::Link("robot bus closed".into())),
        }
    }
}

/// The controller and the cell stepped in turn in one thread.
pub struct LockstepRig<L: ControllerEnd> {
    runner: Runner<L>,
    nodes: CellNodes,
    bus: InProcessBus<256>,
    action_timeout: Duration,
}

impl<L: ControllerEnd> LockstepRig<L> {
    /// Builds the rig around the controller's end of a learner link.
    pub fn new(config: &RigConfig, link: L) -> Result<Self, Error> {
        let controller = Controller::new(config.controller.clone(), RobotModel::sawyer_2f85()?)?;
        let cell = Cell::new(config.cell.clone())?;
        Ok(Self {
            runner: Runner::new(controller, link, config.runner.clone()),
            nodes: CellNodes::new(cell),
            bus: InProcessBus::new(),
            action_timeout: config.lockstep_action_timeout,
        })
    }

    /// The simulated cell (for drawing and reports; policies never see it).
    pub fn cell(&self) -> &Cell {
        self.nodes.cell()
    }

    /// The runner.
    pub fn runner(&self) -> &Runner<L> {
        &self.runner
    }

    /// One control tick: SYNC, the nodes' answers, the observation, the policy's action, the
    /// controller's commands, and the cell's 50 ms of physics.
    pub fn tick(&mut self) -> Result<TickReport, Error> {
        self.observe()?;
        if self.runner.episode_running() {
            self.runner.wait_for_action(self.action_timeout)?;
        }
        self.advance()
    }

    /// A tick's first half: SYNC, the nodes' answers, and the observation sent on the link. A
    /// driver that holds the learner's end itself (a single-threaded environment) calls this, answers
    /// the observation, then calls [`advance`](Self::advance).
    pub fn observe(&mut self) -> Result<(), Error> {
        self.runner.begin_tick(&mut self.bus.endpoint(Side::Controller))?;
        self.nodes.process(&mut self.bus.endpoint(Side::Robot))?;
        self.runner.sense(&mut self.bus.endpoint(Side::Controller))?;
        Ok(())
    }

    /// A tick's second half: the action that has arrived (if any), the controller's commands, and
    /// the cell's 50 ms of physics.
    pub fn advance(&mut self) -> Result<TickReport, Error> {
        let report = self.runner.finish_tick(&mut self.bus.endpoint(Side::Controller))?;
        self.nodes.process(&mut self.bus.endpoint(Side::Robot))?;
        self.nodes.step_tick();
        Ok(report)
    }

    /// Ticks until the learner goes away; between episodes it waits for the learner instead of
    /// stepping an idle cell. `on_tick` sees every tick of an episode.
    pub fn serve(&mut self, mut on_tick: impl FnMut(&Cell, &TickReport)) -> Result<(), Error> {
        loop {
            if self.runner.idle() {
                match self.runner.wait_for_learner(Duration::from_millis(50)) {
                    Ok(_) => {}
                    Err(rt_controller::Error::LinkClosed) => return Ok(()),
                    Err(e) => return Err(e.into()),
                }
                if self.runner.idle() {
                    continue;
                }
            }
            let was_running = self.runner.episode_running();
            match self.tick() {
                Ok(report) => {
                    if was_running || self.runner.episode_running() {
                        on_tick(self.nodes.cell(), &report);
                    }
                }
                Err(Error::Controller(rt_controller::Error::LinkClosed)) => return Ok(()),
                Err(e) => return Err(e),
            }
        }
    }
}

/// A factory of policies, one per learner thread.
pub type PolicyFactory = Box<dyn FnOnce() -> Box<dyn Policy + Send> + Send>;

/// Runs `requests` with the policy from `make_policy` on a cell built from `config`, calling
/// `on_outcome` after each episode and `on_tick` (lockstep only) after every tick.
pub fn run_episodes(
    config: &RigConfig,
    make_policy: PolicyFactory,
    requests: Vec<EpisodeRequest>,
    on_outcome: impl FnMut(&EpisodeOutcome) + Send,
    on_tick: impl FnMut(&Cell, &TickReport),
) -> Result<Option<TimingReport>, Error> {
    match config.link {
        LinkKind::Inproc => {
            let (controller_end, learner_end) = in_process(64);
            drive(
                config,
                move || Ok(controller_end),
                move || Ok(learner_end),
                make_policy,
                requests,
                on_outcome,
                on_tick,
            )
        }
        LinkKind::Tcp => {
            // The learner connects from its thread (the backlog holds it), then the controller
            // accepts: both ends on the loopback interface.
            let listener = TcpListener::bind("127.0.0.1:0")?;
            let address = listener.local_addr()?;
            let accept =
                move || -> Result<TcpControllerEnd, Error> { Ok(TcpControllerEnd::new(listener.accept()?.0)?) };
            let connect =
                move || -> Result<TcpLearnerEnd, Error> { Ok(TcpLearnerEnd::new(TcpStream::connect(address)?)?) };
            drive(config, accept, connect, make_policy, requests, on_outcome, on_tick)
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn drive<C, L>(
    config: &RigConfig,
    controller_end: impl FnOnce() -> Result<C, Error>,
    learner_end: impl FnOnce() -> Result<L, Error> + Send + 'static,
    make_policy: PolicyFactory,
    requests: Vec<EpisodeRequest>,
    mut on_outcome: impl FnMut(&EpisodeOutcome) + Send,
    on_tick: impl FnMut(&Cell, &TickReport),
) -> Result<Option<TimingReport>, Error>
where
    C: ControllerEnd + Send + 'static,
    L: LearnerEnd + Send + 'static,
{
    let (geometry, digest) = (TaskGeometry::of_cell(&config.cell), config.controller.digest());
    let (outcomes_tx, outcomes_rx) = channel::<Result<EpisodeOutcome, Error>>();
    let learner = thread::spawn(move || {
        let run = || -> Result<(), Error> {
            let mut session = LearnerSession::connect(learner_end()?, geometry, digest, Duration::from_secs(30))?;
            let mut policy = make_policy();
            for request in &requests {
                let outcome = session.run_episode(policy.as_mut(), request)?;
                if outcomes_tx.send(Ok(outcome)).is_err() {
                    break;
                }
            }
            Ok(())
        };
        if let Err(e) = run() {
            let _ = outcomes_tx.send(Err(e));
        }
    });
    let timing = thread::scope(|scope| -> Result<Option<TimingReport>, Error> {
        let reporter = scope.spawn(move || -> Result<(), Error> {
            for outcome in outcomes_rx {
                on_outcome(&outcome?);
            }
            Ok(())
        });
        let result = controller_end().and_then(|end| match config.clock {
            Clock::Lockstep => LockstepRig::new(config, end)?.serve(on_tick).map(|()| None),
            Clock::Realtime => run_realtime(config, end).map(Some),
        });
        let reported = reporter.join().map_err(|_| Error::Link("the reporting thread panicked".into()))?;
        let timing = result?;
        reported?;
        Ok(timing)
    })?;
    learner.join().map_err(|_| Error::Link("the learner thread panicked".into()))?;
    Ok(timing)
}

/// Real time: the cell steps its physics on the wall clock in its own thread while the
/// controller runs its 20 Hz loop here, until the learner goes away.
fn run_realtime<C: ControllerEnd + Send>(config: &RigConfig, controller_end: C) -> Result<TimingReport, Error> {
    let controller = Controller::new(config.controller.clone(), RobotModel::sawyer_2f85()?)?;
    let mut runner = Runner::new(controller, controller_end, config.runner.clone());
    let (mut controller_bus, mut robot_bus) = channel_bus();
    let stop = Arc::new(AtomicBool::new(false));
    let cell_config = config.cell.clone();
    let stop_cell = stop.clone();
    let cell_thread = thread::spawn(move || -> Result<(), Error> {
        let mut nodes = CellNodes::new(Cell::new(cell_config)?);
        nodes.run_realtime(&mut robot_bus, &stop_cell, Duration::from_millis(200))?;
        Ok(())
    });
    let setup = request_realtime(40);
    eprintln!("real-time controller: {setup}");
    let period = Duration::from_secs_f64(config.controller.tick_period);
    let result = runner.run_realtime(&mut controller_bus, period, |_| true);
    stop.store(true, Ordering::Relaxed);
    let cell_result = cell_thread.join().map_err(|_| Error::Link("the cell thread panicked".into()))?;
    let timing = match result {
        Ok(t) => t,
        Err(rt_controller::Error::LinkClosed) => runner.timing_report(),
        Err(e) => return Err(e.into()),
    };
    cell_result?;
    Ok(timing)
}
