//! What the networks see and do: the paper's 56 observation features per tick (its real-robot
//! table), stacked over the last three ticks, and the mapping between the networks' action box
//! [−1, 1]⁵ and the link's physical [`Action`].
//!
//! Features are scaled to roughly unit size so no input dominates the first layer: joint torques
//! by the URDF effort limits, wrist force by 50 N, wrist torque by 5 N·m, the last action by the
//! controller's limits; angles, positions and quaternions are used as they are.

use protocol::link::{ACTION_DIM, Action, Observation, Pose};
use rt_controller::config::ActionLimits;

/// Features per tick.
pub const FEATURES: usize = 56;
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

fn push_pose(out: &mut Vec<f32>, pose: &Pose) {
    out.extend_from_slice(&pose.position);
    out.extend_from_slice(&pose.orientation);
}

/// One tick's features, scaled.
pub fn features(obs: &Observation, limits: &ActionLimits) -> [f32; FEATURES] {
    let mut out = Vec::with_capacity(FEATURES);
    out.extend_from_slice(&obs.joint_position);
    out.extend_from_slice(&obs.joint_velocity);
    out.extend(obs.joint_torque.iter().zip(EFFORT).map(|(t, e)| t / e));
    out.extend(obs.wrist_force.iter().map(|f| f / FORCE_SCALE));
    out.extend(obs.wrist_torque.iter().map(|t| t / TORQUE_SCALE));
    push_pose(&mut out, &obs.pinch_pose);
    out.push(obs.finger_angle);
    out.push(obs.finger_velocity);
    out.push(if obs.grasp { 1.0 } else { 0.0 });
    push_pose(&mut out, &obs.peg_pose);
    push_pose(&mut out, &obs.peg_pose_in_pinch);
    out.extend_from_slice(&to_box(&obs.last_action, limits));
    let mut features = [0.0; FEATURES];
    features.copy_from_slice(&out);
    features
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
    fn features_are_fifty_six_and_scaled() {
        let mut obs = Observation::default();
        obs.joint_torque[0] = 40.0;
        obs.wrist_force = [50.0, 0.0, -25.0];
        obs.grasp = true;
        let f = features(&obs, &ActionLimits::default());
        assert_eq!(f[14], 0.5);
        assert_eq!((f[21], f[23]), (1.0, -0.5));
        assert_eq!(f[36], 1.0);
    }
}
