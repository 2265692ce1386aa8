//! The cell as the robot bus's CAN nodes: seven joint drives, the gripper, the wrist sensor, the
//! peg tracker and the cell supervisor, exactly as the protocol's bus map lays them out.
//!
//! [`CellNodes::process`] handles every frame waiting on the bus: a cell reset (answered with
//! reset done), SYNC (answered with every node's state frames, in bus order, then heartbeats every
//! 20th tick), and commands (taken by the drives at once). The drives hold still if a SYNC passes
//! without commands more than `command_timeout_ticks` times in a row: the nodes' own watchdog.
//!
//! [`CellNodes::run_realtime`] is the robot on the wall clock: it answers the bus as frames arrive
//! and steps the physics to keep up with real time; if the SYNCs stop (the controller is gone) the
//! drives hold after a timeout, as real drives do when their master falls silent.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use protocol::bus::CanBus;
use protocol::can::{CommandMode, Frame, GripperState, JointIndex, NmtState, Node, Status};
use protocol::link::OrientationRequest;

use crate::Error;
use crate::arm::JOINTS;
use crate::cell::{Cell, CellCommand, ResetOptions};
use crate::gripper::GripperCommand;

/// Ticks between heartbeats.
pub const HEARTBEAT_TICKS: u32 = 20;

/// Emergency code a node sends when its state cannot be encoded (non-finite: the physics failed).
pub const EMCY_INVALID_STATE: u16 = 0x6100;

/// What one call of [`CellNodes::process`] saw.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct NodeEvents {
    /// SYNC frames answered.
    pub syncs: u32,
    /// Command frames taken.
    pub commands: u32,
    /// Resets performed.
    pub resets: u32,
    /// Frames that failed to decode (ignored).
    pub bad_frames: u32,
}

/// The cell behind its bus nodes.
pub struct CellNodes {
    cell: Cell,
    command: CellCommand,
    /// Command frames received since the last SYNC.
    commands_since_sync: u32,
    /// SYNCs in a row that came without commands before them.
    syncs_without_commands: u32,
    /// How many such SYNCs the drives tolerate before holding.
    command_timeout_ticks: u32,
}

impl CellNodes {
    /// Wraps a cell.
    pub fn new(cell: Cell) -> Self {
        let command = CellCommand::hold(cell.config().gripper.default_force);
        Self { cell, command, commands_since_sync: 0, syncs_without_commands: 0, command_timeout_ticks: 2 }
    }

    /// The cell.
    pub fn cell(&self) -> &Cell {
        &self.cell
    }

    /// The cell, mutably (tests and drawing).
    pub fn cell_mut(&mut self) -> &mut Cell {
        &mut self.cell
    }

    /// Handles every frame waiting on `bus`.
    pub fn process<B: CanBus>(&mut self, bus: &mut B) -> Result<NodeEvents, Error> {
        let mut events = NodeEvents::default();
        loop {
            let raw = match bus.try_recv() {
                Ok(Some(raw)) => raw,
                Ok(None) => return Ok(events),
                Err(e) => return Err(Error::Bus(format!("{e:?}"))),
            };
            let Ok(frame) = Frame::decode(&raw) else {
                events.bad_frames += 1;
                continue;
            };
            match frame {
                Frame::CellReset { seed, orientation, sequence } => {
                    self.reset(seed, orientation);
                    send(bus, &Frame::CellResetDone { seed, sequence, ok: true })?;
                    events.resets += 1;
                }
                Frame::Sync { tick } => {
                    self.on_sync();
                    self.report(bus, tick)?;
                    events.syncs += 1;
                }
                Frame::JointCommand { joint, velocity, mode, .. } => {
                    self.command.joint_velocity[joint.get()] = velocity;
                    self.command.joint_mode = mode;
                    self.commands_since_sync += 1;
                    events.commands += 1;
                }
                Frame::GripperCommand { velocity, force_limit, mode, .. } => {
                    self.command.gripper = GripperCommand { velocity, force_limit, mode };
                    self.commands_since_sync += 1;
                    events.commands += 1;
                }
                // Other nodes' frames and the controller's heartbeat need no answer.
                _ => {}
            }
            self.cell.apply(&self.command);
        }
    }

    fn reset(&mut self, seed: u32, orientation: OrientationRequest) {
        self.cell.reset(u64::from(seed), &ResetOptions { orientation, ..ResetOptions::default() });
        self.command = CellCommand::hold(self.cell.config().gripper.default_force);
        self.syncs_without_commands = 0;
        self.commands_since_sync = 0;
    }

    /// The drives' watchdog: hold still after too many SYNCs without commands.
    fn on_sync(&mut self) {
        if self.commands_since_sync == 0 {
            self.syncs_without_commands += 1;
        } else {
            self.syncs_without_commands = 0;
        }
        self.commands_since_sync = 0;
        if self.syncs_without_commands > self.command_timeout_ticks {
            self.hold_drives();
        }
    }

    /// Every node's state frames for `tick`, in bus order, and heartbeats every 20th tick.
    fn report<B: CanBus>(&mut self, bus: &mut B, tick: u32) -> Result<(), Error> {
        let t = tick as u8;
        let state = self.cell.state();
        let ok = Status { fault: false, saturated: false, enabled: true };
        for j in JointIndex::all() {
            let r = state.joints[j.get()];
            let status = Status { saturated: r.at_limit, ..ok };
            send_state(
                bus,
                &Frame::JointState { joint: j, position: r.position, velocity: r.velocity, tick: t, status },
            )?;
            send_state(bus, &Frame::JointTorque { joint: j, torque: r.torque, tick: t, status })?;
        }
        let g = state.gripper;
        let gripper = GripperState {
            angle: g.angle,
            velocity: g.velocity,
            force: g.force,
            object_detected: g.object_detected,
            moving: g.moving,
            fault: false,
        };
        send_state(bus, &Frame::Gripper { state: gripper, tick: t })?;
        send_state(bus, &Frame::WristForce { force: state.wrench.force, tick: t, status: ok })?;
        send_state(bus, &Frame::WristTorque { torque: state.wrench.torque, tick: t, status: ok })?;
        let p = state.peg.translation.vector;
        let q = state.peg.rotation;
        send_state(bus, &Frame::PegPosition { position: [p.x, p.y, p.z], tick: t, tracked: true })?;
        send_state(bus, &Frame::PegOrientation { orientation: [q.w, q.i, q.j, q.k], tick: t, tracked: true })?;
        if tick.is_multiple_of(HEARTBEAT_TICKS) {
            let nodes = JointIndex::all().map(Node::Joint).chain([
                Node::Gripper,
                Node::WristSensor,
                Node::PegTracker,
                Node::Cell,
            ]);
            for node in nodes {
                send(bus, &Frame::Heartbeat { node, state: NmtState::Operational })?;
            }
        }
        Ok(())
    }

    /// Advances the cell one control tick (lockstep).
    pub fn step_tick(&mut self) {
        self.cell.step_tick();
    }

    /// Holds every drive and the gripper still.
    fn hold_drives(&mut self) {
        self.command = CellCommand { joint_velocity: [0.0; JOINTS], joint_mode: CommandMode::Hold, ..self.command };
        self.command.gripper.mode = CommandMode::Hold;
        self.cell.apply(&self.command);
    }

    /// Runs the nodes on the wall clock until `stop` is set: answers every frame as it arrives and
    /// steps the physics (in slices of at most 10 steps, answering the bus in between) so that
    /// simulated time keeps up with real time. With no SYNC for `sync_timeout` the drives hold.
    pub fn run_realtime<B: CanBus>(
        &mut self,
        bus: &mut B,
        stop: &AtomicBool,
        sync_timeout: Duration,
    ) -> Result<RealtimeStats, Error> {
        let dt = self.cell.config().physics.dt;
        let start = Instant::now();
        let mut last_sync = start;
        let mut stats = RealtimeStats::default();
        let mut holding = false;
        while !stop.load(Ordering::Relaxed) {
            let events = self.process(bus)?;
            stats.syncs += u64::from(events.syncs);
            let now = Instant::now();
            if events.syncs > 0 || events.resets > 0 {
                last_sync = now;
                holding = false;
            } else if !holding && now.duration_since(last_sync) > sync_timeout {
                self.hold_drives();
                holding = true;
                stats.sync_timeouts += 1;
            }
            let due = (now.duration_since(start).as_secs_f64() / dt) as u64;
            stats.max_lag_steps = stats.max_lag_steps.max(due.saturating_sub(stats.steps));
            let mut slice = 0;
            while stats.steps < due && slice < 10 {
                self.cell.physics_step();
                stats.steps += 1;
                slice += 1;
            }
            if stats.steps >= due {
                std::thread::sleep(Duration::from_secs_f64(dt));
            }
        }
        Ok(stats)
    }
}

/// What a real-time run of the nodes did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RealtimeStats {
    /// Physics steps taken.
    pub steps: u64,
    /// SYNC frames answered.
    pub syncs: u64,
    /// The furthest the physics fell behind the wall clock, in steps.
    pub max_lag_steps: u64,
    /// Times the SYNCs stopped long enough for the drives to hold.
    pub sync_timeouts: u64,
}

/// Sends a state frame; a state that cannot be encoded becomes the node's emergency frame.
fn send_state<B: CanBus>(bus: &mut B, frame: &Frame) -> Result<(), Error> {
    match frame.encode() {
        Ok(raw) => bus.send(&raw).map_err(|e| Error::Bus(format!("{e:?}"))),
        Err(protocol::Error::NotFinite(_)) => {
            send(bus, &Frame::Emergency { node: frame.sender(), code: EMCY_INVALID_STATE, register: 1 })
        }
        Err(e) => Err(e.into()),
    }
}

fn send<B: CanBus>(bus: &mut B, frame: &Frame) -> Result<(), Error> {
    let raw = frame.encode()?;
    bus.send(&raw).map_err(|e| Error::Bus(format!("{e:?}")))
}
