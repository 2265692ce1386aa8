//! The learner link: messages between the controller and a learner (or any policy).
//!
//! One conversation, in order:
//!
//! 1. the learner sends [`LearnerMsg::Hello`]; the controller answers [`ControllerMsg::Hello`] with its
//!    own version and configuration digest, or [`ControllerMsg::Rejected`];
//! 2. the learner sends [`LearnerMsg::StartEpisode`]; once the cell has been reset the controller
//!    answers [`ControllerMsg::EpisodeStarted`];
//! 3. every tick the controller sends [`ControllerMsg::Observation`] tagged with the episode and tick;
//!    the learner answers with [`LearnerMsg::Action`] carrying the same tag. The controller applies an
//!    action in the tick after the observation it answers; an action that arrives later than that is
//!    stale and dropped (and counted);
//! 4. the episode ends with [`ControllerMsg::EpisodeEnd`] and its [`EndReason`], after the step limit,
//!    a safety stop, or the learner's [`LearnerMsg::Stop`]. A learner that stops after an
//!    observation sends the stop before that observation's action: a lockstep controller finishes
//!    the tick as soon as the action is in, so a stop sent after it may be applied a tick late.
//!
//! Messages are postcard-encoded into caller buffers; every message type has a `MAX_ENCODED_LEN`
//! ([`WireMessage`]). On byte streams each message travels in one [`crate::framing`] frame.

use postcard::experimental::max_size::MaxSize;
use serde::{Deserialize, Serialize, de::DeserializeOwned};

use crate::Error;
use crate::framing;

/// Version of the learner link and CAN map; both ends must agree exactly.
pub const PROTOCOL_VERSION: u16 = 1;

/// Which episode and tick a message belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, MaxSize)]
pub struct Tag {
    /// Episode id, chosen by the learner at [`LearnerMsg::StartEpisode`].
    pub episode: u32,
    /// Control tick within the episode, from 0.
    pub tick: u32,
}

/// Handshake: protocol version and a digest of the sender's configuration.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, MaxSize)]
pub struct Hello {
    /// Must equal [`PROTOCOL_VERSION`] on both sides.
    pub protocol_version: u16,
    /// Digest of the configuration the sender runs (controller) or was built for (learner); the
    /// controller refuses any other (`ControllerConfig::digest`: tick period, episode length,
    /// action limits, safety thresholds).
    pub config_digest: u64,
}

/// Why the controller refused a handshake or a request.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, MaxSize)]
pub enum RejectReason {
    /// The learner speaks another protocol version; the controller's is given.
    VersionMismatch {
        /// The controller's [`PROTOCOL_VERSION`].
        controller_version: u16,
    },
    /// The learner expects another controller configuration; the controller's digest is given.
    DigestMismatch {
        /// The controller's configuration digest.
        controller_digest: u64,
    },
    /// A request arrived that the controller cannot take in its current state.
    NotNow,
    /// The robot cell did not confirm the reset in time.
    ResetFailed,
}

/// The initial tip orientation a learner asks the cell for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, MaxSize)]
pub enum OrientationRequest {
    /// Whatever the random drop gives (both orientations equally likely).
    #[default]
    Random,
    /// The tip already matches the hole.
    Right,
    /// The tip is 30° off about the roll axis: the peg must be reoriented first.
    Wrong,
}

/// Request and confirmation of a new episode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, MaxSize)]
pub struct EpisodeStart {
    /// The episode being started; `tick` is 0.
    pub tag: Tag,
    /// Seed of the cell's random reset.
    pub seed: u32,
    /// Requested initial tip orientation.
    pub orientation: OrientationRequest,
}

/// Where a fault stop came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, MaxSize)]
pub enum FaultSource {
    /// A bus node's state frames were missing or stale for too many ticks (node id).
    StaleNode(u8),
    /// A bus node sent an emergency frame (node id).
    NodeEmergency(u8),
    /// The robot bus itself failed (send queue full, interface down).
    Bus,
    /// The state the nodes reported is physically impossible (non-finite, out of range).
    InvalidState,
}

/// Why an episode ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, MaxSize)]
pub enum EndReason {
    /// The episode ran its full length.
    Steps,
    /// A principal axis of the wrist force (or torque) exceeded its limit.
    WrenchLimit,
    /// Too many consecutive ticks without a valid action.
    Watchdog,
    /// A bus or node fault stopped the arm.
    Fault(FaultSource),
    /// The learner asked to stop.
    Stopped,
}

/// Counters the controller keeps per episode, reported with its end.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, MaxSize)]
pub struct EpisodeCounters {
    /// Ticks at which no action for the previous observation had arrived (zero velocity held).
    pub actions_missed: u32,
    /// Actions rejected as non-finite or absurd (zero velocity held).
    pub actions_rejected: u32,
    /// Actions that arrived after their deadline or for another episode (dropped).
    pub actions_stale: u32,
    /// Ticks at which the QP failed and damped least squares was used instead.
    pub qp_fallbacks: u32,
    /// Ticks at which the output check had to clamp the QP's joint velocities.
    pub output_clamps: u32,
    /// Ticks at which some bus node's state was missing or stale.
    pub bus_stale_ticks: u32,
}

/// End of an episode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, MaxSize)]
pub struct EpisodeEnd {
    /// The episode and the tick at which it ended.
    pub tag: Tag,
    /// Why it ended.
    pub reason: EndReason,
    /// What the controller counted during the episode.
    pub counters: EpisodeCounters,
}

/// A pose: position in metres and orientation as a unit quaternion `[w, x, y, z]`, world frame.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, MaxSize)]
pub struct Pose {
    /// Position, metres.
    pub position: [f32; 3],
    /// Orientation quaternion `[w, x, y, z]`.
    pub orientation: [f32; 4],
}

/// The 5-D action of the paper: what the learner asks the arm to do during one tick.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, MaxSize)]
pub struct Action {
    /// Pinch-point linear velocity, m/s, world frame (clamped to 0.05 m/s by the controller).
    pub linear_velocity: [f32; 3],
    /// Gripper rotation rate about the vertical axis, rad/s.
    pub yaw_rate: f32,
    /// Finger velocity, rad/s (positive closes).
    pub finger_velocity: f32,
}

/// Number of scalars in an [`Action`].
pub const ACTION_DIM: usize = 5;

impl Action {
    /// The action as a flat array `[vx, vy, vz, yaw_rate, finger_velocity]`.
    pub fn to_array(&self) -> [f32; ACTION_DIM] {
        let [vx, vy, vz] = self.linear_velocity;
        [vx, vy, vz, self.yaw_rate, self.finger_velocity]
    }

    /// The inverse of [`Action::to_array`].
    pub fn from_array(a: [f32; ACTION_DIM]) -> Self {
        Self { linear_velocity: [a[0], a[1], a[2]], yaw_rate: a[3], finger_velocity: a[4] }
    }
}

/// One tick's observation: the paper's real-robot observation table.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, MaxSize)]
pub struct Observation {
    /// Joint angles, rad.
    pub joint_position: [f32; 7],
    /// Joint velocities, rad/s.
    pub joint_velocity: [f32; 7],
    /// Joint torques, N·m.
    pub joint_torque: [f32; 7],
    /// Wrist force in the sensor frame, N.
    pub wrist_force: [f32; 3],
    /// Wrist torque in the sensor frame, N·m.
    pub wrist_torque: [f32; 3],
    /// Pose of the gripper's pinch point.
    pub pinch_pose: Pose,
    /// Finger angle, rad (0 = fully open).
    pub finger_angle: f32,
    /// Finger velocity, rad/s.
    pub finger_velocity: f32,
    /// The gripper's object detection: fingers stopped on an object before closing fully.
    pub grasp: bool,
    /// Pose of the peg (handle centre) from the tracker.
    pub peg_pose: Pose,
    /// Pose of the peg in the pinch frame.
    pub peg_pose_in_pinch: Pose,
    /// The action applied during the tick that led here (zero when held).
    pub last_action: Action,
}

/// A tagged observation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, MaxSize)]
pub struct ObservationMsg {
    /// Episode and tick of the state.
    pub tag: Tag,
    /// The state.
    pub observation: Observation,
}

/// A tagged action; the tag is that of the observation it answers.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, MaxSize)]
pub struct ActionMsg {
    /// Episode and tick of the observation answered.
    pub tag: Tag,
    /// The action.
    pub action: Action,
}

/// Everything a learner sends to the controller.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, MaxSize)]
pub enum LearnerMsg {
    /// Handshake.
    Hello(Hello),
    /// Reset the cell and start an episode.
    StartEpisode(EpisodeStart),
    /// The action for an observation.
    Action(ActionMsg),
    /// End the running episode now (reason [`EndReason::Stopped`]).
    Stop(Tag),
}

/// Everything the controller sends to a learner.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, MaxSize)]
pub enum ControllerMsg {
    /// Handshake answer.
    Hello(Hello),
    /// A handshake or request was refused.
    Rejected(RejectReason),
    /// The cell is reset; tick 0's observation follows.
    EpisodeStarted(EpisodeStart),
    /// One tick's observation.
    Observation(ObservationMsg),
    /// The episode is over.
    EpisodeEnd(EpisodeEnd),
}

/// A message that crosses the learner link.
pub trait WireMessage: Serialize + DeserializeOwned + MaxSize {
    /// The longest postcard encoding of any value of this type.
    const MAX_ENCODED_LEN: usize = Self::POSTCARD_MAX_SIZE;
    /// The longest stream frame of any value of this type, delimiters included.
    const MAX_FRAME_LEN: usize = framing::max_frame_len(Self::MAX_ENCODED_LEN);
}

impl WireMessage for Hello {}
impl WireMessage for EpisodeStart {}
impl WireMessage for EpisodeEnd {}
impl WireMessage for ObservationMsg {}
impl WireMessage for ActionMsg {}
impl WireMessage for LearnerMsg {}
impl WireMessage for ControllerMsg {}

/// Size of a buffer that holds the encoding of any link message.
pub const MAX_MESSAGE_LEN: usize = max(LearnerMsg::MAX_ENCODED_LEN, ControllerMsg::MAX_ENCODED_LEN);
/// Size of a buffer that holds the stream frame of any link message.
pub const MAX_FRAME_LEN: usize = framing::max_frame_len(MAX_MESSAGE_LEN);
/// Buffer size of a [`framing::FrameDecoder`] that reads any link message.
pub const DECODER_LEN: usize = MAX_FRAME_LEN - 2;

const fn max(a: usize, b: usize) -> usize {
    if a > b { a } else { b }
}

/// Encodes `msg` into `buf` and returns the encoded bytes.
pub fn encode<'b, T: WireMessage>(msg: &T, buf: &'b mut [u8]) -> Result<&'b [u8], Error> {
    Ok(postcard::to_slice(msg, buf)?)
}

/// Decodes exactly one `T` from `bytes`. Trailing bytes are an error, and so is any encoding other
/// than the one [`encode`] produces (postcard alone accepts over-long varints), so every message
/// has exactly one valid encoding.
pub fn decode<T: WireMessage>(bytes: &[u8]) -> Result<T, Error> {
    let (msg, rest) = postcard::take_from_bytes::<T>(bytes)?;
    if !rest.is_empty() {
        return Err(Error::TrailingBytes);
    }
    let mut canonical = [0u8; MAX_MESSAGE_LEN];
    if encode(&msg, &mut canonical)? != bytes {
        return Err(Error::NonCanonical);
    }
    Ok(msg)
}

/// Encodes `msg` as one stream frame into `out` and returns the frame's bytes.
pub fn encode_framed<'b, T: WireMessage>(msg: &T, out: &'b mut [u8]) -> Result<&'b [u8], Error> {
    let mut payload = [0u8; MAX_MESSAGE_LEN];
    let n = encode(msg, &mut payload)?.len();
    let len = framing::encode_frame(&payload[..n], out)?;
    Ok(&out[..len])
}
