//! The robot's state as the controller reads it off the bus in one tick.

use protocol::can::{Frame, GripperState, JointIndex, Node, Status};

use crate::robot::JOINTS;

/// One joint drive's reading.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct JointReading {
    /// Angle, rad.
    pub position: f64,
    /// Velocity, rad/s.
    pub velocity: f64,
    /// Torque, N·m.
    pub torque: f64,
    /// Drive status.
    pub status: Status,
}

/// The peg tracker's reading.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PegReading {
    /// Position, m.
    pub position: [f64; 3],
    /// Orientation `[w, x, y, z]`.
    pub orientation: [f64; 4],
    /// Whether the tracker sees the peg.
    pub tracked: bool,
}

impl Default for PegReading {
    fn default() -> Self {
        Self { position: [0.0; 3], orientation: [1.0, 0.0, 0.0, 0.0], tracked: false }
    }
}

/// Frames a node must deliver each tick: joint state + torque, gripper state, wrist force +
/// torque, peg position + orientation (bit masks per state node).
const REQUIRED: [u8; Node::STATE_NODES] = [0b11, 0b11, 0b11, 0b11, 0b11, 0b11, 0b11, 0b01, 0b11, 0b11];

/// The latest state of every node, and which nodes delivered all their frames for this tick.
///
/// The runner calls [`BusSnapshot::begin_tick`] when it sends SYNC and [`BusSnapshot::absorb`] for
/// every frame received before the tick's deadline. Frames tagged with another tick are late or
/// early: they are counted and ignored. Values persist across ticks, so a node that misses a tick
/// keeps its last values while it is reported missing.
#[derive(Debug, Clone, PartialEq)]
pub struct BusSnapshot {
    /// Joint drives.
    pub joints: [JointReading; JOINTS],
    /// Gripper.
    pub gripper: GripperState,
    /// Wrist force, sensor frame, N.
    pub wrist_force: [f64; 3],
    /// Wrist torque, sensor frame, N·m.
    pub wrist_torque: [f64; 3],
    /// Wrist sensor status.
    pub wrist_status: Status,
    /// Peg tracker.
    pub peg: PegReading,
    /// The first emergency frame seen this tick: node and error code.
    pub emergency: Option<(Node, u16)>,
    /// Tick this snapshot is being filled for.
    pub tick: u32,
    /// Frames ignored this tick because they carried another tick.
    pub off_tick_frames: u32,
    received: [u8; Node::STATE_NODES],
}

impl Default for BusSnapshot {
    fn default() -> Self {
        Self {
            joints: [JointReading::default(); JOINTS],
            gripper: GripperState::default(),
            wrist_force: [0.0; 3],
            wrist_torque: [0.0; 3],
            wrist_status: Status::default(),
            peg: PegReading::default(),
            emergency: None,
            tick: 0,
            off_tick_frames: 0,
            received: [0; Node::STATE_NODES],
        }
    }
}

impl BusSnapshot {
    /// Starts collecting the frames of `tick`.
    pub fn begin_tick(&mut self, tick: u32) {
        self.tick = tick;
        self.received = [0; Node::STATE_NODES];
        self.emergency = None;
        self.off_tick_frames = 0;
    }

    /// Takes one decoded frame off the bus.
    pub fn absorb(&mut self, frame: &Frame) {
        let now = self.tick as u8;
        let mut mark = |node: Node, bit: u8, tick: u8| -> bool {
            if tick != now {
                self.off_tick_frames += 1;
                return false;
            }
            if let Some(slot) = node.state_slot() {
                self.received[slot] |= bit;
            }
            true
        };
        match *frame {
            Frame::JointState { joint, position, velocity, tick, status } if mark(Node::Joint(joint), 0b01, tick) => {
                let j = &mut self.joints[joint.get()];
                j.position = position;
                j.velocity = velocity;
                j.status = status;
            }
            Frame::JointTorque { joint, torque, tick, status } if mark(Node::Joint(joint), 0b10, tick) => {
                self.joints[joint.get()].torque = torque;
                self.joints[joint.get()].status = status;
            }
            Frame::Gripper { state, tick } if mark(Node::Gripper, 0b01, tick) => {
                self.gripper = state;
            }
            Frame::WristForce { force, tick, status } if mark(Node::WristSensor, 0b01, tick) => {
                self.wrist_force = force;
                self.wrist_status = status;
            }
            Frame::WristTorque { torque, tick, status } if mark(Node::WristSensor, 0b10, tick) => {
                self.wrist_torque = torque;
                self.wrist_status = status;
            }
            Frame::PegPosition { position, tick, tracked } if mark(Node::PegTracker, 0b01, tick) => {
                self.peg.position = position;
                self.peg.tracked = tracked;
            }
            Frame::PegOrientation { orientation, tick, tracked } if mark(Node::PegTracker, 0b10, tick) => {
                self.peg.orientation = orientation;
                self.peg.tracked &= tracked;
            }
            Frame::Emergency { node, code, .. } => {
                self.emergency.get_or_insert((node, code));
            }
            // Heartbeats, SYNC, commands and reset frames carry no state.
            _ => {}
        }
    }

    /// Whether `node` delivered every state frame of this tick.
    pub fn is_fresh(&self, node: Node) -> bool {
        node.state_slot().is_none_or(|slot| self.received[slot] == REQUIRED[slot])
    }

    /// The state nodes that have not (yet) delivered all their frames this tick, in bus order.
    pub fn missing(&self) -> impl Iterator<Item = Node> + '_ {
        state_nodes().filter(|n| !self.is_fresh(*n))
    }

    /// Whether every state node delivered this tick.
    pub fn complete(&self) -> bool {
        self.missing().next().is_none()
    }
}

/// The nodes that report state, in bus order.
pub fn state_nodes() -> impl Iterator<Item = Node> {
    JointIndex::all().map(Node::Joint).chain([Node::Gripper, Node::WristSensor, Node::PegTracker])
}
