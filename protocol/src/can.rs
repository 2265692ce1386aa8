//! The robot bus map: classic CAN 2.0A frames (11-bit ids, up to 8 data bytes) between the controller
//! and the nodes of the cell, laid out like CANopen (function code + node id).
//!
//! # Nodes
//!
//! | node id | node |
//! |---|---|
//! | 1–7 | joint drives `right_j0` … `right_j6` (node = joint index + 1) |
//! | 8 | gripper (Robotiq 2F-85) |
//! | 9 | wrist force/torque sensor (Robotiq FT300) |
//! | 10 | peg tracker |
//! | 11 | cell supervisor (episode resets) |
//! | 127 | controller |
//!
//! # Frames
//!
//! All multi-byte fields are little-endian. `tick` is the low byte of the SYNC tick that the frame
//! answers or belongs to, so a receiver can tell a fresh frame from a late one. `status` bits: bit 0
//! fault, bit 1 saturated or at a limit, bit 2 enabled; other bits are reserved and must be 0.
//!
//! | id | name | from → to | len | payload (byte offsets) | scale |
//! |---|---|---|---|---|---|
//! | `0x010` | cell reset | controller → cell | 6 | 0–3 seed u32, 4 orientation u8 (0 random, 1 right, 2 wrong), 5 sequence u8 | – |
//! | `0x011` | cell reset done | cell → controller | 6 | 0–3 seed u32, 4 sequence u8, 5 ok u8 (0/1) | – |
//! | `0x080` | SYNC | controller → all | 4 | 0–3 tick u32 | – |
//! | `0x080`+n | emergency | node n → controller | 8 | 0–1 error code u16, 2 error register u8, 3–7 zero | – |
//! | `0x181`–`0x187` | joint state | joint → controller | 8 | 0–3 position i32, 4–5 velocity i16, 6 tick, 7 status | 1 µrad; 0.2 mrad/s |
//! | `0x281`–`0x287` | joint torque | joint → controller | 4 | 0–1 torque i16, 2 tick, 3 status | 0.01 N·m |
//! | `0x188` | gripper state | gripper → controller | 7 | 0–1 finger angle i16, 2–3 finger velocity i16, 4 grip force u8, 5 flags (bit 0 object detected, bit 1 moving, bit 2 fault), 6 tick | 0.1 mrad; 1 mrad/s; 1 N |
//! | `0x189` | wrist force | F/T → controller | 8 | 0–5 Fx, Fy, Fz i16, 6 tick, 7 status | 0.01 N (the FT300's own) |
//! | `0x289` | wrist torque | F/T → controller | 8 | 0–5 Mx, My, Mz i16, 6 tick, 7 status | 0.001 N·m (the FT300's own) |
//! | `0x18A` | peg position | tracker → controller | 8 | 0–5 x, y, z i16, 6 tick, 7 tracked u8 (0/1) | 0.05 mm, world frame |
//! | `0x28A` | peg orientation | tracker → controller | 8 | 0–5 three smallest quaternion components i16, 6 tick, 7 bits 0–1 index (w, x, y, z) of the omitted largest component, bit 7 tracked | 1/(32767·√2) |
//! | `0x201`–`0x207` | joint velocity command | controller → joint | 6 | 0–3 velocity i32, 4 tick, 5 mode (0 hold, 1 velocity) | 1 µrad/s |
//! | `0x208` | gripper command | controller → gripper | 5 | 0–1 finger velocity i16, 2 force limit u8, 3 tick, 4 mode (0 hold, 1 velocity) | 1 mrad/s; 1 N |
//! | `0x700`+n | heartbeat | node n → all | 1 | 0 state (0 boot-up, 4 stopped, 5 operational, 127 pre-operational) | – |
//!
//! The omitted quaternion component is the largest in magnitude and is made non-negative, so it is
//! recovered as `sqrt(1 − a² − b² − c²)`; each of the other three is at most 1/√2 in magnitude.
//! One exception keeps decoding canonical: an orientation that is exactly the decoding of a frame
//! that omitted another component (a near tie of the two largest) is sent as that frame again.
//!
//! # One tick on the bus
//!
//! 1. The controller sends SYNC with the tick number.
//! 2. Every node answers with its state frames in node order: for each joint 1–7 its state then its
//!    torque, then gripper state, wrist force, wrist torque, peg position, peg orientation.
//! 3. The controller sends the seven joint velocity commands in joint order, then the gripper
//!    command, all tagged with the tick. Drives and gripper apply them until the next tick's commands.
//! 4. Every 20th tick (once a second), after its state frames, each node sends a heartbeat, and the
//!    controller sends its own after its commands.
//!
//! Between episodes the controller sends a cell reset and waits for the cell's reset done with the
//! same sequence number; state frames resume at the next SYNC. A node with a problem sends an
//! emergency frame at once, outside this order.
//!
//! Fixed-point encoding saturates at the field's range (as a sensor saturates) and sets the
//! saturated bit; NaN or infinite values are refused with [`Error::NotFinite`].

use crate::Error;
use crate::link::OrientationRequest;

/// Largest classic (base-format) CAN identifier.
pub const MAX_STANDARD_ID: u16 = 0x7FF;

/// A raw classic CAN frame as it travels on the bus.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RawFrame {
    /// 11-bit identifier.
    pub id: u16,
    /// Data length, 0–8.
    pub len: u8,
    /// Data bytes; bytes past `len` are zero.
    pub data: [u8; 8],
}

impl RawFrame {
    /// A frame with the given id and data; fails on a wide id or more than 8 bytes.
    pub fn new(id: u16, data: &[u8]) -> Result<Self, Error> {
        if id > MAX_STANDARD_ID {
            return Err(Error::InvalidCanId(id));
        }
        if data.len() > 8 {
            return Err(Error::InvalidField("len"));
        }
        let mut frame = Self { id, len: data.len() as u8, data: [0; 8] };
        frame.data[..data.len()].copy_from_slice(data);
        Ok(frame)
    }

    /// The frame's data bytes.
    pub fn payload(&self) -> &[u8] {
        &self.data[..usize::from(self.len.min(8))]
    }
}

/// Index of an arm joint, 0–6.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct JointIndex(u8);

impl JointIndex {
    /// Number of arm joints.
    pub const COUNT: usize = 7;

    /// The joint index `i`, if `i < 7`.
    pub const fn new(i: u8) -> Option<Self> {
        if (i as usize) < Self::COUNT { Some(Self(i)) } else { None }
    }

    /// All seven joints in order.
    pub fn all() -> impl Iterator<Item = JointIndex> {
        (0..Self::COUNT as u8).map(JointIndex)
    }

    /// The index as a `usize`.
    pub const fn get(self) -> usize {
        self.0 as usize
    }
}

/// A node of the robot bus.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Node {
    /// A joint drive.
    Joint(JointIndex),
    /// The gripper.
    Gripper,
    /// The wrist force/torque sensor.
    WristSensor,
    /// The peg tracker.
    PegTracker,
    /// The cell supervisor that performs episode resets.
    Cell,
    /// The controller.
    Controller,
}

impl Node {
    /// The nodes that answer SYNC with state frames, in bus order.
    pub const STATE_NODES: usize = 10;

    /// The CANopen-style node id.
    pub const fn id(self) -> u8 {
        match self {
            Node::Joint(j) => j.0 + 1,
            Node::Gripper => 8,
            Node::WristSensor => 9,
            Node::PegTracker => 10,
            Node::Cell => 11,
            Node::Controller => 127,
        }
    }

    /// The node with id `id`, if the map defines one.
    pub const fn from_id(id: u8) -> Option<Self> {
        match id {
            1..=7 => Some(Node::Joint(JointIndex(id - 1))),
            8 => Some(Node::Gripper),
            9 => Some(Node::WristSensor),
            10 => Some(Node::PegTracker),
            11 => Some(Node::Cell),
            127 => Some(Node::Controller),
            _ => None,
        }
    }

    /// Index of a state-reporting node in 0..[`Node::STATE_NODES`], in bus order.
    pub const fn state_slot(self) -> Option<usize> {
        match self {
            Node::Joint(j) => Some(j.0 as usize),
            Node::Gripper => Some(7),
            Node::WristSensor => Some(8),
            Node::PegTracker => Some(9),
            Node::Cell | Node::Controller => None,
        }
    }
}

/// Status bits common to the state frames of drives and sensors.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Status {
    /// The node reports a fault.
    pub fault: bool,
    /// A value saturated its field or the node sits at a limit.
    pub saturated: bool,
    /// The node is enabled (drive powered, sensor streaming).
    pub enabled: bool,
}

impl Status {
    fn to_byte(self) -> u8 {
        u8::from(self.fault) | (u8::from(self.saturated) << 1) | (u8::from(self.enabled) << 2)
    }

    fn from_byte(b: u8) -> Result<Self, Error> {
        if b & !0b111 != 0 {
            return Err(Error::InvalidField("status"));
        }
        Ok(Self { fault: b & 1 != 0, saturated: b & 2 != 0, enabled: b & 4 != 0 })
    }
}

/// The command mode of a drive or of the gripper.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum CommandMode {
    /// Hold still (zero velocity, brakes where fitted).
    #[default]
    Hold,
    /// Track the commanded velocity.
    Velocity,
}

impl CommandMode {
    fn to_byte(self) -> u8 {
        match self {
            CommandMode::Hold => 0,
            CommandMode::Velocity => 1,
        }
    }

    fn from_byte(b: u8) -> Result<Self, Error> {
        match b {
            0 => Ok(CommandMode::Hold),
            1 => Ok(CommandMode::Velocity),
            _ => Err(Error::InvalidField("mode")),
        }
    }
}

/// CANopen NMT states carried by heartbeats.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NmtState {
    /// Just booted.
    BootUp,
    /// Stopped.
    Stopped,
    /// Operational.
    Operational,
    /// Pre-operational.
    PreOperational,
}

impl NmtState {
    fn to_byte(self) -> u8 {
        match self {
            NmtState::BootUp => 0,
            NmtState::Stopped => 4,
            NmtState::Operational => 5,
            NmtState::PreOperational => 127,
        }
    }

    fn from_byte(b: u8) -> Result<Self, Error> {
        match b {
            0 => Ok(NmtState::BootUp),
            4 => Ok(NmtState::Stopped),
            5 => Ok(NmtState::Operational),
            127 => Ok(NmtState::PreOperational),
            _ => Err(Error::InvalidField("nmt state")),
        }
    }
}

/// State of the 2F-85 gripper.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct GripperState {
    /// Finger angle, rad (0 open, 0.8 closed).
    pub angle: f64,
    /// Finger velocity, rad/s (positive closes).
    pub velocity: f64,
    /// Grip force, N.
    pub force: f64,
    /// Object detected: the fingers stopped on something before closing fully.
    pub object_detected: bool,
    /// The fingers are moving.
    pub moving: bool,
    /// The gripper reports a fault.
    pub fault: bool,
}

/// Every frame of the bus map, decoded into SI units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Frame {
    /// Start of a tick.
    Sync {
        /// Tick number.
        tick: u32,
    },
    /// Reset the cell for a new episode.
    CellReset {
        /// Seed of the cell's random reset.
        seed: u32,
        /// Requested tip orientation.
        orientation: OrientationRequest,
        /// Sequence number echoed by [`Frame::CellResetDone`].
        sequence: u8,
    },
    /// The cell finished a reset.
    CellResetDone {
        /// Seed used.
        seed: u32,
        /// Sequence number of the request.
        sequence: u8,
        /// Whether the reset succeeded.
        ok: bool,
    },
    /// A node reports a problem.
    Emergency {
        /// The reporting node.
        node: Node,
        /// CANopen-style error code.
        code: u16,
        /// CANopen-style error register.
        register: u8,
    },
    /// Joint position and velocity.
    JointState {
        /// Which joint.
        joint: JointIndex,
        /// Angle, rad.
        position: f64,
        /// Velocity, rad/s.
        velocity: f64,
        /// Low byte of the tick.
        tick: u8,
        /// Drive status.
        status: Status,
    },
    /// Joint torque.
    JointTorque {
        /// Which joint.
        joint: JointIndex,
        /// Torque, N·m.
        torque: f64,
        /// Low byte of the tick.
        tick: u8,
        /// Drive status.
        status: Status,
    },
    /// Gripper state.
    Gripper {
        /// The state.
        state: GripperState,
        /// Low byte of the tick.
        tick: u8,
    },
    /// Wrist force in the sensor frame.
    WristForce {
        /// Force, N.
        force: [f64; 3],
        /// Low byte of the tick.
        tick: u8,
        /// Sensor status.
        status: Status,
    },
    /// Wrist torque in the sensor frame.
    WristTorque {
        /// Torque, N·m.
        torque: [f64; 3],
        /// Low byte of the tick.
        tick: u8,
        /// Sensor status.
        status: Status,
    },
    /// Peg position, world frame.
    PegPosition {
        /// Position, m.
        position: [f64; 3],
        /// Low byte of the tick.
        tick: u8,
        /// Whether the tracker sees the peg.
        tracked: bool,
    },
    /// Peg orientation, world frame.
    PegOrientation {
        /// Unit quaternion `[w, x, y, z]`.
        orientation: [f64; 4],
        /// Low byte of the tick.
        tick: u8,
        /// Whether the tracker sees the peg.
        tracked: bool,
    },
    /// Joint velocity command.
    JointCommand {
        /// Which joint.
        joint: JointIndex,
        /// Velocity, rad/s.
        velocity: f64,
        /// Low byte of the tick.
        tick: u8,
        /// Hold or track.
        mode: CommandMode,
    },
    /// Gripper command.
    GripperCommand {
        /// Finger velocity, rad/s (positive closes).
        velocity: f64,
        /// Grip force limit, N.
        force_limit: f64,
        /// Low byte of the tick.
        tick: u8,
        /// Hold or track.
        mode: CommandMode,
    },
    /// A node is alive.
    Heartbeat {
        /// The node.
        node: Node,
        /// Its NMT state.
        state: NmtState,
    },
}

/// Function codes (the id without the node part).
mod function {
    pub const CELL_RESET: u16 = 0x010;
    pub const CELL_RESET_DONE: u16 = 0x011;
    pub const SYNC: u16 = 0x080;
    pub const EMERGENCY: u16 = 0x080;
    pub const TPDO1: u16 = 0x180;
    pub const RPDO1: u16 = 0x200;
    pub const TPDO2: u16 = 0x280;
    pub const HEARTBEAT: u16 = 0x700;
}

/// Counts per unit of each fixed-point field.
mod scale {
    pub const JOINT_POSITION: f64 = 1e6; // 1 µrad
    pub const JOINT_VELOCITY: f64 = 5e3; // 0.2 mrad/s
    pub const JOINT_TORQUE: f64 = 1e2; // 0.01 N·m
    pub const JOINT_COMMAND: f64 = 1e6; // 1 µrad/s
    pub const FINGER_ANGLE: f64 = 1e4; // 0.1 mrad
    pub const FINGER_VELOCITY: f64 = 1e3; // 1 mrad/s
    pub const FORCE: f64 = 1e2; // 0.01 N
    pub const TORQUE: f64 = 1e3; // 0.001 N·m
    pub const PEG_POSITION: f64 = 2e4; // 0.05 mm
    /// 32767·√2: each non-largest quaternion component lies in [−1/√2, 1/√2].
    pub const QUATERNION: f64 = 32767.0 * core::f64::consts::SQRT_2;
}

/// Rounds half away from zero; saturating in the `as` cast.
fn round(x: f64) -> i64 {
    if x >= 0.0 { (x + 0.5) as i64 } else { (x - 0.5) as i64 }
}

/// Square root of a value in [0, 1] by Newton's method (core has no `sqrt`); deterministic.
fn sqrt_unit(x: f64) -> f64 {
    if x <= 0.0 {
        return 0.0;
    }
    let mut r = f64::from_bits((x.to_bits() >> 1) + (1023u64 << 51));
    for _ in 0..6 {
        r = 0.5 * (r + x / r);
    }
    r
}

/// A fixed-point field being encoded: tracks whether any value saturated.
#[derive(Default)]
struct Encoder {
    saturated: bool,
}

impl Encoder {
    fn fixed(
        &mut self,
        value: f64,
        counts_per_unit: f64,
        min: i64,
        max: i64,
        name: &'static str,
    ) -> Result<i64, Error> {
        if !value.is_finite() {
            return Err(Error::NotFinite(name));
        }
        let raw = round(value * counts_per_unit);
        if raw < min || raw > max {
            self.saturated = true;
        }
        Ok(raw.clamp(min, max))
    }

    fn i16(&mut self, value: f64, counts_per_unit: f64, name: &'static str) -> Result<[u8; 2], Error> {
        Ok((self.fixed(value, counts_per_unit, i16::MIN.into(), i16::MAX.into(), name)? as i16).to_le_bytes())
    }

    fn i32(&mut self, value: f64, counts_per_unit: f64, name: &'static str) -> Result<[u8; 4], Error> {
        Ok((self.fixed(value, counts_per_unit, i32::MIN.into(), i32::MAX.into(), name)? as i32).to_le_bytes())
    }

    fn u8(&mut self, value: f64, name: &'static str) -> Result<u8, Error> {
        Ok(self.fixed(value, 1.0, 0, 255, name)? as u8)
    }
}

fn i16_at(d: &[u8], at: usize, counts_per_unit: f64) -> f64 {
    f64::from(i16::from_le_bytes([d[at], d[at + 1]])) / counts_per_unit
}

fn i32_at(d: &[u8], at: usize, counts_per_unit: f64) -> f64 {
    f64::from(i32::from_le_bytes([d[at], d[at + 1], d[at + 2], d[at + 3]])) / counts_per_unit
}

fn u32_at(d: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([d[at], d[at + 1], d[at + 2], d[at + 3]])
}

fn bool_at(d: &[u8], at: usize, name: &'static str) -> Result<bool, Error> {
    match d[at] {
        0 => Ok(false),
        1 => Ok(true),
        _ => Err(Error::InvalidField(name)),
    }
}

fn vec3_at(d: &[u8], counts_per_unit: f64) -> [f64; 3] {
    [i16_at(d, 0, counts_per_unit), i16_at(d, 2, counts_per_unit), i16_at(d, 4, counts_per_unit)]
}

fn orientation_to_byte(o: OrientationRequest) -> u8 {
    match o {
        OrientationRequest::Random => 0,
        OrientationRequest::Right => 1,
        OrientationRequest::Wrong => 2,
    }
}

fn orientation_from_byte(b: u8) -> Result<OrientationRequest, Error> {
    match b {
        0 => Ok(OrientationRequest::Random),
        1 => Ok(OrientationRequest::Right),
        2 => Ok(OrientationRequest::Wrong),
        _ => Err(Error::InvalidField("orientation")),
    }
}

/// Encodes a unit quaternion `[w, x, y, z]` as three components and the index of the omitted one,
/// the largest but for the near-tie exception of the module's doc; returns the six data bytes and
/// the index.
fn encode_quaternion(q: [f64; 4]) -> Result<([u8; 6], u8), Error> {
    if q.iter().any(|c| !c.is_finite()) {
        return Err(Error::NotFinite("orientation"));
    }
    let norm2: f64 = q.iter().map(|c| c * c).sum();
    if norm2 < 1e-12 {
        return Err(Error::InvalidField("orientation"));
    }
    // The omitted component is rebuilt from the other three, so after quantisation a near tie can
    // rebuild it just smaller than one sent, and omitting the largest of a decoded orientation
    // would pick another component. An orientation that some encoding decodes to exactly keeps
    // that encoding, so every decoded orientation re-encodes to the same bytes; any other omits
    // its largest component.
    let largest = largest_component(&q);
    for other in (0..4).filter(|&i| i != largest) {
        let data = encode_quaternion_omitting(q, norm2, other)?;
        if decode_quaternion(&data, other) == q {
            return Ok((data, other as u8));
        }
    }
    Ok((encode_quaternion_omitting(q, norm2, largest)?, largest as u8))
}

/// The index of `q`'s component of largest magnitude, the first of equals.
fn largest_component(q: &[f64; 4]) -> usize {
    (1..4).fold(0, |largest, i| if q[i].abs() > q[largest].abs() { i } else { largest })
}

/// `q` (of squared norm `norm2`) normalised, signed so that component `largest` is non-negative
/// (q and −q are one rotation), and its other three components quantised.
fn encode_quaternion_omitting(q: [f64; 4], norm2: f64, largest: usize) -> Result<[u8; 6], Error> {
    let k = if q[largest] < 0.0 { -1.0 } else { 1.0 } / sqrt_unit_any(norm2);
    let mut out = [0u8; 6];
    let mut enc = Encoder::default();
    for (slot, i) in (0..4).filter(|&i| i != largest).enumerate() {
        out[2 * slot..2 * slot + 2].copy_from_slice(&enc.i16(q[i] * k, scale::QUATERNION, "orientation")?);
    }
    Ok(out)
}

/// Square root of any positive value (scales into [0, 1] by powers of four first).
fn sqrt_unit_any(mut x: f64) -> f64 {
    let mut factor = 1.0;
    while x > 1.0 {
        x *= 0.25;
        factor *= 2.0;
    }
    sqrt_unit(x) * factor
}

fn decode_quaternion(d: &[u8], largest: usize) -> [f64; 4] {
    let small = vec3_at(d, scale::QUATERNION);
    let rest: f64 = small.iter().map(|c| c * c).sum();
    let mut q = [0.0; 4];
    let mut it = small.iter();
    for (i, c) in q.iter_mut().enumerate() {
        *c = if i == largest { sqrt_unit((1.0 - rest).max(0.0)) } else { *it.next().unwrap_or(&0.0) };
    }
    q
}

impl Frame {
    /// The frame's CAN identifier.
    pub fn id(&self) -> u16 {
        let node_id = |n: Node| u16::from(n.id());
        match self {
            Frame::Sync { .. } => function::SYNC,
            Frame::CellReset { .. } => function::CELL_RESET,
            Frame::CellResetDone { .. } => function::CELL_RESET_DONE,
            Frame::Emergency { node, .. } => function::EMERGENCY + node_id(*node),
            Frame::JointState { joint, .. } => function::TPDO1 + node_id(Node::Joint(*joint)),
            Frame::JointTorque { joint, .. } => function::TPDO2 + node_id(Node::Joint(*joint)),
            Frame::Gripper { .. } => function::TPDO1 + node_id(Node::Gripper),
            Frame::WristForce { .. } => function::TPDO1 + node_id(Node::WristSensor),
            Frame::WristTorque { .. } => function::TPDO2 + node_id(Node::WristSensor),
            Frame::PegPosition { .. } => function::TPDO1 + node_id(Node::PegTracker),
            Frame::PegOrientation { .. } => function::TPDO2 + node_id(Node::PegTracker),
            Frame::JointCommand { joint, .. } => function::RPDO1 + node_id(Node::Joint(*joint)),
            Frame::GripperCommand { .. } => function::RPDO1 + node_id(Node::Gripper),
            Frame::Heartbeat { node, .. } => function::HEARTBEAT + node_id(*node),
        }
    }

    /// The node that sends this frame.
    pub fn sender(&self) -> Node {
        match self {
            Frame::Sync { .. } | Frame::CellReset { .. } => Node::Controller,
            Frame::JointCommand { .. } | Frame::GripperCommand { .. } => Node::Controller,
            Frame::CellResetDone { .. } => Node::Cell,
            Frame::Emergency { node, .. } | Frame::Heartbeat { node, .. } => *node,
            Frame::JointState { joint, .. } | Frame::JointTorque { joint, .. } => Node::Joint(*joint),
            Frame::Gripper { .. } => Node::Gripper,
            Frame::WristForce { .. } | Frame::WristTorque { .. } => Node::WristSensor,
            Frame::PegPosition { .. } | Frame::PegOrientation { .. } => Node::PegTracker,
        }
    }

    /// Encodes the frame into its raw form. Fixed-point fields saturate at their range (setting the
    /// saturated status bit where the frame has one); non-finite values are refused.
    pub fn encode(&self) -> Result<RawFrame, Error> {
        let mut d = [0u8; 8];
        let mut e = Encoder::default();
        let len: usize = match *self {
            Frame::Sync { tick } => {
                d[..4].copy_from_slice(&tick.to_le_bytes());
                4
            }
            Frame::CellReset { seed, orientation, sequence } => {
                d[..4].copy_from_slice(&seed.to_le_bytes());
                d[4] = orientation_to_byte(orientation);
                d[5] = sequence;
                6
            }
            Frame::CellResetDone { seed, sequence, ok } => {
                d[..4].copy_from_slice(&seed.to_le_bytes());
                d[4] = sequence;
                d[5] = u8::from(ok);
                6
            }
            Frame::Emergency { code, register, .. } => {
                d[..2].copy_from_slice(&code.to_le_bytes());
                d[2] = register;
                8
            }
            Frame::JointState { position, velocity, tick, status, .. } => {
                d[..4].copy_from_slice(&e.i32(position, scale::JOINT_POSITION, "joint position")?);
                d[4..6].copy_from_slice(&e.i16(velocity, scale::JOINT_VELOCITY, "joint velocity")?);
                d[6] = tick;
                d[7] = saturate(status, &e).to_byte();
                8
            }
            Frame::JointTorque { torque, tick, status, .. } => {
                d[..2].copy_from_slice(&e.i16(torque, scale::JOINT_TORQUE, "joint torque")?);
                d[2] = tick;
                d[3] = saturate(status, &e).to_byte();
                4
            }
            Frame::Gripper { state, tick } => {
                d[..2].copy_from_slice(&e.i16(state.angle, scale::FINGER_ANGLE, "finger angle")?);
                d[2..4].copy_from_slice(&e.i16(state.velocity, scale::FINGER_VELOCITY, "finger velocity")?);
                d[4] = e.u8(state.force, "grip force")?;
                d[5] = u8::from(state.object_detected) | (u8::from(state.moving) << 1) | (u8::from(state.fault) << 2);
                d[6] = tick;
                7
            }
            Frame::WristForce { force: v, tick, status } | Frame::WristTorque { torque: v, tick, status } => {
                let (s, name) = if matches!(self, Frame::WristForce { .. }) {
                    (scale::FORCE, "wrist force")
                } else {
                    (scale::TORQUE, "wrist torque")
                };
                for (i, c) in v.iter().enumerate() {
                    d[2 * i..2 * i + 2].copy_from_slice(&e.i16(*c, s, name)?);
                }
                d[6] = tick;
                d[7] = saturate(status, &e).to_byte();
                8
            }
            Frame::PegPosition { position, tick, tracked } => {
                for (i, c) in position.iter().enumerate() {
                    d[2 * i..2 * i + 2].copy_from_slice(&e.i16(*c, scale::PEG_POSITION, "peg position")?);
                }
                d[6] = tick;
                d[7] = u8::from(tracked);
                8
            }
            Frame::PegOrientation { orientation, tick, tracked } => {
                let (bytes, largest) = encode_quaternion(orientation)?;
                d[..6].copy_from_slice(&bytes);
                d[6] = tick;
                d[7] = largest | (u8::from(tracked) << 7);
                8
            }
            Frame::JointCommand { velocity, tick, mode, .. } => {
                d[..4].copy_from_slice(&e.i32(velocity, scale::JOINT_COMMAND, "joint velocity command")?);
                d[4] = tick;
                d[5] = mode.to_byte();
                6
            }
            Frame::GripperCommand { velocity, force_limit, tick, mode } => {
                d[..2].copy_from_slice(&e.i16(velocity, scale::FINGER_VELOCITY, "finger velocity command")?);
                d[2] = e.u8(force_limit, "grip force limit")?;
                d[3] = tick;
                d[4] = mode.to_byte();
                5
            }
            Frame::Heartbeat { state, .. } => {
                d[0] = state.to_byte();
                1
            }
        };
        RawFrame::new(self.id(), &d[..len])
    }

    /// Decodes a raw frame; any id, length or field the map does not define is an error.
    pub fn decode(raw: &RawFrame) -> Result<Frame, Error> {
        if raw.id > MAX_STANDARD_ID {
            return Err(Error::InvalidCanId(raw.id));
        }
        let d = &raw.data;
        let expect = |len: u8| {
            if raw.len == len { Ok(()) } else { Err(Error::CanLength { id: raw.id, expected: len, got: raw.len }) }
        };
        let node_of = |id: u16, function: u16| Node::from_id((id - function) as u8);
        let id = raw.id;
        let frame = match id {
            function::CELL_RESET => {
                expect(6)?;
                Frame::CellReset { seed: u32_at(d, 0), orientation: orientation_from_byte(d[4])?, sequence: d[5] }
            }
            function::CELL_RESET_DONE => {
                expect(6)?;
                Frame::CellResetDone { seed: u32_at(d, 0), sequence: d[4], ok: bool_at(d, 5, "ok")? }
            }
            function::SYNC => {
                expect(4)?;
                Frame::Sync { tick: u32_at(d, 0) }
            }
            0x081..=0x0FF => {
                let node = node_of(id, function::EMERGENCY).ok_or(Error::UnknownCanId(id))?;
                expect(8)?;
                if d[3..].iter().any(|&b| b != 0) {
                    return Err(Error::InvalidField("emergency reserved bytes"));
                }
                Frame::Emergency { node, code: u16::from_le_bytes([d[0], d[1]]), register: d[2] }
            }
            0x701..=0x77F => {
                let node = node_of(id, function::HEARTBEAT).ok_or(Error::UnknownCanId(id))?;
                expect(1)?;
                Frame::Heartbeat { node, state: NmtState::from_byte(d[0])? }
            }
            _ => {
                let function = id & 0x780;
                let node = Node::from_id((id & 0x7F) as u8).ok_or(Error::UnknownCanId(id))?;
                Self::decode_pdo(function, node, raw, expect)?
            }
        };
        if raw.data[usize::from(raw.len)..].iter().any(|&b| b != 0) {
            return Err(Error::InvalidField("bytes past len"));
        }
        Ok(frame)
    }

    fn decode_pdo(
        function: u16,
        node: Node,
        raw: &RawFrame,
        expect: impl Fn(u8) -> Result<(), Error>,
    ) -> Result<Frame, Error> {
        let d = &raw.data;
        Ok(match (function, node) {
            (function::TPDO1, Node::Joint(joint)) => {
                expect(8)?;
                Frame::JointState {
                    joint,
                    position: i32_at(d, 0, scale::JOINT_POSITION),
                    velocity: i16_at(d, 4, scale::JOINT_VELOCITY),
                    tick: d[6],
                    status: Status::from_byte(d[7])?,
                }
            }
            (function::TPDO2, Node::Joint(joint)) => {
                expect(4)?;
                Frame::JointTorque {
                    joint,
                    torque: i16_at(d, 0, scale::JOINT_TORQUE),
                    tick: d[2],
                    status: Status::from_byte(d[3])?,
                }
            }
            (function::TPDO1, Node::Gripper) => {
                expect(7)?;
                if d[5] & !0b111 != 0 {
                    return Err(Error::InvalidField("gripper flags"));
                }
                Frame::Gripper {
                    state: GripperState {
                        angle: i16_at(d, 0, scale::FINGER_ANGLE),
                        velocity: i16_at(d, 2, scale::FINGER_VELOCITY),
                        force: f64::from(d[4]),
                        object_detected: d[5] & 1 != 0,
                        moving: d[5] & 2 != 0,
                        fault: d[5] & 4 != 0,
                    },
                    tick: d[6],
                }
            }
            (function::TPDO1, Node::WristSensor) => {
                expect(8)?;
                Frame::WristForce { force: vec3_at(d, scale::FORCE), tick: d[6], status: Status::from_byte(d[7])? }
            }
            (function::TPDO2, Node::WristSensor) => {
                expect(8)?;
                Frame::WristTorque { torque: vec3_at(d, scale::TORQUE), tick: d[6], status: Status::from_byte(d[7])? }
            }
            (function::TPDO1, Node::PegTracker) => {
                expect(8)?;
                Frame::PegPosition {
                    position: vec3_at(d, scale::PEG_POSITION),
                    tick: d[6],
                    tracked: bool_at(d, 7, "tracked")?,
                }
            }
            (function::TPDO2, Node::PegTracker) => {
                expect(8)?;
                if d[7] & 0b0111_1100 != 0 {
                    return Err(Error::InvalidField("orientation index"));
                }
                let small = vec3_at(d, scale::QUATERNION);
                if small.iter().map(|c| c * c).sum::<f64>() > 1.0 {
                    return Err(Error::InvalidField("orientation"));
                }
                Frame::PegOrientation {
                    orientation: decode_quaternion(d, usize::from(d[7] & 0b11)),
                    tick: d[6],
                    tracked: d[7] & 0x80 != 0,
                }
            }
            (function::RPDO1, Node::Joint(joint)) => {
                expect(6)?;
                Frame::JointCommand {
                    joint,
                    velocity: i32_at(d, 0, scale::JOINT_COMMAND),
                    tick: d[4],
                    mode: CommandMode::from_byte(d[5])?,
                }
            }
            (function::RPDO1, Node::Gripper) => {
                expect(5)?;
                Frame::GripperCommand {
                    velocity: i16_at(d, 0, scale::FINGER_VELOCITY),
                    force_limit: f64::from(d[2]),
                    tick: d[3],
                    mode: CommandMode::from_byte(d[4])?,
                }
            }
            _ => return Err(Error::UnknownCanId(raw.id)),
        })
    }
}

/// The status with the saturated bit set if the encoder saturated any field.
fn saturate(status: Status, e: &Encoder) -> Status {
    Status { saturated: status.saturated || e.saturated, ..status }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sqrt_is_accurate() {
        for i in 0..=1000 {
            let x = f64::from(i) / 1000.0;
            let r = sqrt_unit(x);
            assert!((r * r - x).abs() < 1e-15, "{x}");
        }
        assert!((sqrt_unit_any(9.0) - 3.0).abs() < 1e-14);
    }

    #[test]
    fn saturation_sets_status_bit() {
        let f = Frame::WristForce { force: [400.0, 0.0, -1.0], tick: 3, status: Status::default() };
        let raw = f.encode().unwrap();
        match Frame::decode(&raw).unwrap() {
            Frame::WristForce { force, status, .. } => {
                assert_eq!(force[0], 327.67);
                assert!(status.saturated);
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn nan_is_refused() {
        let f = Frame::JointCommand { joint: JointIndex(0), velocity: f64::NAN, tick: 0, mode: CommandMode::Velocity };
        assert_eq!(f.encode(), Err(Error::NotFinite("joint velocity command")));
    }
}
