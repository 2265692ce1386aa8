//! What the networks see and do: the paper's observation features per tick (its real-robot
//! table), stacked over the last three ticks, and the mapping between the networks' action box
//! [−1, 1]⁵ and the link's physical [`Action`].
//!
//! Features are scaled to roughly unit size so no input dominates the first layer: joint torques
//! by the URDF effort limits, wrist force by 50 N, wrist torque by 5 N·m, the last action by the
//! controller's limits, positions by 10 cm. Two departures from the paper's table, for the
//! learner's sake:
//!
//! - **Positions are relative to the hole** (the point on its axis the insertion reward measures
//!   the tip against), not to the robot's base: the pinch point and the peg vary by about
//!   ±8.5 cm around 0.6 m from the base, and insertion needs millimetres, so raw metres hid what
//!   matters in the seventh significant figure.
//! - **Orientations are the first two columns of the rotation matrix** (6 values), not the
//!   quaternion (4). A quaternion and its negation are the same orientation, and the bus keeps
//!   the largest component positive ([`protocol::can`]), so the observed quaternion jumps from q
//!   to −q at some yaws, and on one face of the peg at a sub-milliradian tilt. The matrix's
//!   columns change continuously with the orientation and name it uniquely (Zhou et al., "On the
//!   Continuity of Rotation Representations in Neural Networks", 2019).
//!
//! | features | count | scale, range |
//! |---|---|---|
//! | joint positions, rad | 7 | as they are, within the joint limits (URDF, 2.98–4.71) |
//! | joint velocities, rad/s | 7 | as they are, within ±3.5 |
//! | joint torques | 7 | ÷ URDF effort limits, within [−1, 1] |
//! | wrist force, torque | 3 + 3 | ÷ 50 N and ÷ 5 N·m, within ±4 |
//! | pinch position − hole, orientation | 3 + 6 | ÷ 10 cm, within ±5 (the cell); matrix entries in [−1, 1] |
//! | finger angle, velocity, grasp | 3 | rad and rad/s within ±4; 0 or 1 |
//! | peg position − hole, orientation | 3 + 6 | ÷ 10 cm, within ±5 (the cell); matrix entries in [−1, 1] |
//! | peg in the pinch frame: position, orientation | 3 + 6 | ÷ 10 cm, within ±5; matrix entries in [−1, 1] |
//! | the last action, in the box | 5 | [−1, 1] |

use nalgebra::Vector3;
use protocol::link::{ACTION_DIM, Action, Observation, Pose};
use rt_controller::config::ActionLimits;

use crate::pose::rotation;
use crate::rewards::TaskGeometry;
use crate::rig::RigConfig;

/// Features per tick.
pub const FEATURES: usize = 62;
/// Ticks stacked into one network input.
pub const STACK: usize = 3;
/// Width of the network's observation input.
pub const STACKED: usize = FEATURES * STACK;

/// Sawyer joint effort limits, N·m (URDF, `robot/facts/sawyer_2f85.toml`).
const EFFORT: [f32; 7] = [80.0, 80.0, 40.0, 40.0, 9.0, 9.0, 9.0];
/// Scale of the wrist force, N.
const FORCE_SCALE: f32 = 50.0;
/// Scale of the wrist torque, N·m.
const TORQUE_SCALE: f32 = 5.0;
/// Scale of positions, m.
const POSITION_SCALE: f32 = 0.1;

/// What turns an observation into features: the controller's action limits (for the last
/// action) and the hole's position (the origin of the positions).
#[derive(Debug, Clone, PartialEq)]
pub struct FeatureFrame {
    limits: ActionLimits,
    origin: [f32; 3],
}

impl FeatureFrame {
    /// The frame of a cell with `geometry`, under a controller with `limits`.
    pub fn new(limits: ActionLimits, geometry: &TaskGeometry) -> Self {
        Self { limits, origin: geometry.hole_target.coords.map(|x| x as f32).into() }
    }

    /// The frame of a rig's cell and controller.
    pub fn of_rig(config: &RigConfig) -> Self {
        Self::new(config.controller.action.clone(), &TaskGeometry::of_cell(&config.cell))
    }

    /// The controller's action limits.
    pub fn limits(&self) -> &ActionLimits {
        &self.limits
    }

    /// One tick's features, scaled.
    pub fn features(&self, obs: &Observation) -> [f32; FEATURES] {
        let mut out = Vec::with_capacity(FEATURES);
        out.extend_from_slice(&obs.joint_position);
        out.extend_from_slice(&obs.joint_velocity);
        out.extend(obs.joint_torque.iter().zip(EFFORT).map(|(t, e)| t / e));
        out.extend(obs.wrist_force.iter().map(|f| f / FORCE_SCALE));
        out.extend(obs.wrist_torque.iter().map(|t| t / TORQUE_SCALE));
        push_pose(&mut out, &obs.pinch_pose, self.origin);
        out.push(obs.finger_angle);
        out.push(obs.finger_velocity);
        out.push(if obs.grasp { 1.0 } else { 0.0 });
        push_pose(&mut out, &obs.peg_pose, self.origin);
        push_pose(&mut out, &obs.peg_pose_in_pinch, [0.0; 3]);
        out.extend_from_slice(&to_box(&obs.last_action, &self.limits));
        let mut features = [0.0; FEATURES];
        features.copy_from_slice(&out);
        features
    }
}

/// A pose's position relative to `origin`, scaled, then its orientation as two matrix columns.
fn push_pose(out: &mut Vec<f32>, pose: &Pose, origin: [f32; 3]) {
    out.extend(pose.position.iter().zip(origin).map(|(p, o)| (p - o) / POSITION_SCALE));
    out.extend(orientation_columns(pose));
}

/// The first two columns of a pose's rotation matrix: where its x and y axes point.
pub fn orientation_columns(pose: &Pose) -> [f32; 6] {
    let r = rotation(pose);
    let (x, y) = (r * Vector3::x(), r * Vector3::y());
    [x.x, x.y, x.z, y.x, y.y, y.z].map(|v| v as f32)
}

/// The controller's scale of each action dimension.
fn scales(limits: &ActionLimits) -> [f32; ACTION_DIM] {
    let (v, yaw, finger) =
        (limits.max_linear_speed as f32, limits.max_yaw_rate as f32, limits.max_finger_velocity as f32);
    [v, v, v, yaw, finger]
}

/// A network action in [−1, 1]⁵ (clipped to it) as the link's physical action.
pub fn from_box(action: &[f32], limits: &ActionLimits) -> Action {
    let s = scales(limits);
    let x = |i: usize| action.get(i).copied().unwrap_or(0.0).clamp(-1.0, 1.0) * s[i];
    Action { linear_velocity: [x(0), x(1), x(2)], yaw_rate: x(3), finger_velocity: x(4) }
}

/// A physical action as a point of the network's box.
pub fn to_box(action: &Action, limits: &ActionLimits) -> [f32; ACTION_DIM] {
    let s = scales(limits);
    let a = action.to_array();
    std::array::from_fn(|i| a[i] / s[i])
}

/// The last three ticks' features, oldest first; an episode's first tick fills every slot.
#[derive(Debug, Clone, PartialEq)]
pub struct ObservationStack {
    ticks: [[f32; FEATURES]; STACK],
    filled: bool,
}

impl Default for ObservationStack {
    fn default() -> Self {
        Self { ticks: [[0.0; FEATURES]; STACK], filled: false }
    }
}

impl ObservationStack {
    /// Forgets the episode: the next push fills every slot.
    pub fn reset(&mut self) {
        self.filled = false;
    }

    /// Adds the newest tick and returns the stacked input.
    pub fn push(&mut self, tick: [f32; FEATURES]) -> Vec<f32> {
        if self.filled {
            self.ticks.rotate_left(1);
            self.ticks[STACK - 1] = tick;
        } else {
            self.ticks = [tick; STACK];
            self.filled = true;
        }
        self.ticks.concat()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn actions_round_trip_through_the_box_and_are_clipped() {
        let limits = ActionLimits::default();
        let physical = from_box(&[0.5, -1.0, 2.0, 0.25, -0.5], &limits);
        assert_eq!(physical.linear_velocity, [0.025, -0.05, 0.05]);
        let back = to_box(&physical, &limits);
        for (b, e) in back.iter().zip([0.5, -1.0, 1.0, 0.25, -0.5]) {
            assert!((b - e).abs() < 1e-6);
        }
    }

    #[test]
    fn the_stack_keeps_the_last_three_ticks_oldest_first() {
        let tick = |v: f32| [v; FEATURES];
        let mut stack = ObservationStack::default();
        let first = stack.push(tick(1.0));
        assert_eq!(first.len(), STACKED);
        assert!(first.iter().all(|&x| x == 1.0), "the first tick fills every slot");
        stack.push(tick(2.0));
        let third = stack.push(tick(3.0));
        let fourth = stack.push(tick(4.0));
        assert_eq!((third[0], third[FEATURES], third[2 * FEATURES]), (1.0, 2.0, 3.0));
        assert_eq!((fourth[0], fourth[FEATURES], fourth[2 * FEATURES]), (2.0, 3.0, 4.0));
        stack.reset();
        assert!(stack.push(tick(9.0)).iter().all(|&x| x == 9.0));
    }

    #[test]
    fn features_are_scaled_and_positions_are_relative_to_the_hole() {
        let geometry = TaskGeometry::of_cell(&sim_target::CellConfig::default());
        let frame = FeatureFrame::new(ActionLimits::default(), &geometry);
        let mut obs = Observation::default();
        obs.joint_torque[0] = 40.0;
        obs.wrist_force = [50.0, 0.0, -25.0];
        obs.grasp = true;
        let hole = geometry.hole_target;
        obs.peg_pose.position = [hole.x as f32 + 0.05, hole.y as f32, hole.z as f32 - 0.001];
        obs.peg_pose.orientation = [1.0, 0.0, 0.0, 0.0];
        let f = frame.features(&obs);
        assert_eq!(f[14], 0.5);
        assert_eq!((f[21], f[23]), (1.0, -0.5));
        assert_eq!(f[38], 1.0, "grasp");
        // The peg 5 cm beyond the hole along x and 1 mm under it, upright.
        let peg = &f[39..48];
        assert!((peg[0] - 0.5).abs() < 1e-5 && peg[1].abs() < 1e-5 && (peg[2] + 0.01).abs() < 1e-5, "{peg:?}");
        assert_eq!(&peg[3..], &[1.0, 0.0, 0.0, 0.0, 1.0, 0.0]);
    }
}
