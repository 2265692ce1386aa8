//! The seven rewards of the paper's appendix and the shaped reward, from the observation alone.
//!
//! The observation carries the pinch and peg poses, the finger angle and the grasp signal; the
//! task geometry (where the hole is, how far the tip is from the handle's centre) is fixed and
//! known, as on the real cell.
//!
//! # The tanh scale ε
//!
//! The paper leaves ε open. Ours makes the argument of tanh equal to 1 at a characteristic
//! distance (where the reward is 1 − tanh²(1) ≈ 0.42):
//!
//! | reward | tolerance | ε | characteristic distance |
//! |---|---|---|---|
//! | reach | [0.055, 0.055, 0.02] m | 0.2 | 5 tolerances: 27 cm across, 10 cm in height |
//! | open, closed | 1e-9 rad | 5e-9 | 0.2 rad of finger angle (a quarter of the stroke) |
//! | push | [0.02, 0.02, 0.02] m | 0.1 | 10 tolerances: 20 cm |
//!
//! so each reward still gives a gradient across the whole cell.

use nalgebra::{Point3, Vector3};
use protocol::link::{Observation, Pose};

use crate::pose::{position, rotation};
use serde::Serialize;

/// Number of rewards (tasks): the six auxiliary intentions and insert.
pub const TASKS: usize = 7;

/// The tasks, in the order rewards are stored; `Insert` is the main task.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
pub enum Task {
    /// Move the pinch point to the peg.
    Reach,
    /// Open the fingers.
    Open,
    /// Close the fingers on the peg.
    Grasp,
    /// Lift the peg.
    Lift,
    /// Bring the tip near the hole.
    Push,
    /// Point the peg along the insertion direction.
    Align,
    /// Put the tip into the hole (main task).
    Insert,
}

impl Task {
    /// All tasks in reward order.
    pub const ALL: [Task; TASKS] =
        [Task::Reach, Task::Open, Task::Grasp, Task::Lift, Task::Push, Task::Align, Task::Insert];

    /// The task's index in reward vectors.
    pub fn index(self) -> usize {
        self as usize
    }

    /// Lower-case name, for logs and files.
    pub fn name(self) -> &'static str {
        match self {
            Task::Reach => "reach",
            Task::Open => "open",
            Task::Grasp => "grasp",
            Task::Lift => "lift",
            Task::Push => "push",
            Task::Align => "align",
            Task::Insert => "insert",
        }
    }
}

/// The fixed geometry the rewards need.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TaskGeometry {
    /// The point on the hole axis the tip is measured against, world frame, m.
    pub hole_target: Point3<f64>,
    /// Direction of insertion (unit), world frame.
    pub insertion_axis: Vector3<f64>,
    /// Distance from the handle's centre to the tip's end along the peg's +x axis, m.
    pub tip_offset: f64,
    /// Finger angle when open, rad.
    pub open_angle: f64,
    /// Finger angle when fully closed, rad.
    pub closed_angle: f64,
}

impl TaskGeometry {
    /// The geometry of the simulated cell's configuration.
    pub fn of_cell(config: &sim_target::CellConfig) -> Self {
        let entrance = Point3::from(config.layout.hole_entrance);
        Self {
            hole_target: entrance + Vector3::y() * config.layout.hole_target_depth,
            insertion_axis: Vector3::y(),
            tip_offset: f64::from(sim_target::geometry::TIP_END_X) / 1000.0,
            open_angle: 0.0,
            closed_angle: sim_target::gripper::MAX_ANGLE,
        }
    }
}

/// Reach tolerance, m.
pub const REACH_TOLERANCE: [f64; 3] = [0.055, 0.055, 0.02];
/// Finger-angle tolerance of open and closed, rad.
pub const FINGER_TOLERANCE: f64 = 1e-9;
/// Lift: no reward at or below this peg height, m.
pub const LIFT_MIN: f64 = 0.08;
/// Lift: full reward at or above this peg height, m.
pub const LIFT_DESIRED: f64 = 0.18;
/// Push tolerance, m.
pub const PUSH_TOLERANCE: [f64; 3] = [0.02, 0.02, 0.02];
/// Insert tolerance, m.
pub const INSERT_TOLERANCE: [f64; 3] = [0.005, 0.005, 0.005];
/// Insert needs at least this alignment, 1 − α/π.
pub const INSERT_ALIGNMENT: f64 = 0.8;

/// ε of reach.
pub const REACH_EPSILON: f64 = 0.2;
/// ε of open and closed.
pub const FINGER_EPSILON: f64 = 5e-9;
/// ε of push.
pub const PUSH_EPSILON: f64 = 0.1;

/// The range every task's reward lies in, and so the shaped reward, their mean.
pub const REWARD_RANGE: [f64; 2] = [0.0, 1.0];

/// The paper's tolerance reward: 1 within tolerance, else 1 − tanh²(‖Δ/tol‖·ε).
pub fn tolerance_reward(scaled_distance: f64, epsilon: f64) -> f64 {
    if scaled_distance <= 1.0 { 1.0 } else { 1.0 - (scaled_distance * epsilon).tanh().powi(2) }
}

fn scaled(delta: &Vector3<f64>, tolerance: &[f64; 3]) -> f64 {
    Vector3::new(delta.x / tolerance[0], delta.y / tolerance[1], delta.z / tolerance[2]).norm()
}

/// The peg's tip point from its observed pose.
pub fn tip_point(peg: &Pose, geometry: &TaskGeometry) -> Point3<f64> {
    position(peg) + rotation(peg) * Vector3::x() * geometry.tip_offset
}

/// The angle α between the peg's long axis (towards the tip) and the insertion direction, rad.
pub fn alignment_angle(peg: &Pose, geometry: &TaskGeometry) -> f64 {
    (rotation(peg) * Vector3::x()).angle(&geometry.insertion_axis)
}

/// Every reward of one observation, in [`Task`] order.
pub fn rewards(obs: &Observation, geometry: &TaskGeometry) -> [f64; TASKS] {
    let peg = position(&obs.peg_pose);
    let pinch = position(&obs.pinch_pose);
    let angle = f64::from(obs.finger_angle);
    let reach = tolerance_reward(scaled(&(pinch - peg), &REACH_TOLERANCE), REACH_EPSILON);
    let finger = |desired: f64| tolerance_reward((angle - desired).abs() / FINGER_TOLERANCE, FINGER_EPSILON);
    let open = finger(geometry.open_angle);
    let grasp = 0.5 * (finger(geometry.closed_angle) + if obs.grasp { 1.0 } else { 0.0 });
    let lift = ((peg.z - LIFT_MIN) / (LIFT_DESIRED - LIFT_MIN)).clamp(0.0, 1.0);
    let tip_error = tip_point(&obs.peg_pose, geometry) - geometry.hole_target;
    let push = tolerance_reward(scaled(&tip_error, &PUSH_TOLERANCE), PUSH_EPSILON);
    let align = 1.0 - alignment_angle(&obs.peg_pose, geometry) / std::f64::consts::PI;
    let inserted = scaled(&tip_error, &INSERT_TOLERANCE) <= 1.0 && align >= INSERT_ALIGNMENT;
    [reach, open, grasp, lift, push, align, if inserted { 1.0 } else { 0.0 }]
}

/// The shaped reward of the MPO baseline: the mean of the seven.
pub fn shaped(rewards: &[f64; TASKS]) -> f64 {
    rewards.iter().sum::<f64>() / TASKS as f64
}

/// Ticks of uninterrupted insertion that make an episode a success.
pub const SUCCESS_TICKS: u32 = 20;

/// Tracks success: the insert reward at 1 for [`SUCCESS_TICKS`] consecutive ticks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SuccessTracker {
    run: u32,
    /// The tick at which the success was reached (the 20th tick of the run), if it was.
    pub succeeded_at: Option<u32>,
    /// The first tick at which the insert reward was 1, if any.
    pub first_insert: Option<u32>,
}

impl SuccessTracker {
    /// Records tick `tick`'s insert reward.
    pub fn record(&mut self, tick: u32, insert: f64) {
        if insert >= 1.0 {
            self.first_insert.get_or_insert(tick);
            self.run += 1;
            if self.run >= SUCCESS_TICKS && self.succeeded_at.is_none() {
                self.succeeded_at = Some(tick);
            }
        } else {
            self.run = 0;
        }
    }

    /// Whether the episode has succeeded.
    pub fn succeeded(&self) -> bool {
        self.succeeded_at.is_some()
    }
}
