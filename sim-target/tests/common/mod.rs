//! Test helpers: a small Cartesian driver for the arm (damped least squares on a numerical
//! Jacobian of the cell's own arm model), so tests can move the wrist along scripted paths.
#![allow(dead_code)]

use nalgebra::{Isometry3, SMatrix, Translation3, UnitQuaternion, Vector3, Vector6};
use protocol::can::CommandMode;
use sim_target::arm::JOINTS;
use sim_target::gripper::GripperCommand;
use sim_target::scene::Part;
use sim_target::{Cell, CellCommand, CellConfig};

pub fn cell() -> Cell {
    Cell::new(CellConfig::default()).unwrap()
}

fn pinch_of(cell: &Cell, q: &[f64; JOINTS]) -> Isometry3<f64> {
    let model = cell.arm_model();
    let mut poses = vec![Isometry3::identity(); model.links.len()];
    model.link_poses(q, &mut poses);
    poses[model.pinch_link]
}

/// Joint velocities that move the pinch point at `v` (m/s) and turn it at `yaw_rate`, keeping
/// the gripper pointing down.
pub fn joint_velocities(cell: &Cell, v: Vector3<f64>, yaw_rate: f64) -> [f64; JOINTS] {
    let q = cell.joint_positions();
    let p0 = pinch_of(cell, &q);
    let mut jac = SMatrix::<f64, 6, JOINTS>::zeros();
    let h = 1e-6;
    for j in 0..JOINTS {
        let mut qp = q;
        qp[j] += h;
        let p1 = pinch_of(cell, &qp);
        let dp = (p1.translation.vector - p0.translation.vector) / h;
        let dr = (p1.rotation * p0.rotation.inverse()).scaled_axis() / h;
        for i in 0..3 {
            jac[(i, j)] = dp[i];
            jac[(i + 3, j)] = dr[i];
        }
    }
    let approach = p0.rotation * Vector3::z();
    let tilt = approach.cross(&-Vector3::z()) * 2.0;
    let twist = Vector6::new(v.x, v.y, v.z, tilt.x, tilt.y, yaw_rate);
    let jt = jac.transpose();
    let lhs = jt * jac + SMatrix::<f64, JOINTS, JOINTS>::identity() * 1e-6;
    let qdot = lhs.cholesky().unwrap().solve(&(jt * twist));
    std::array::from_fn(|j| qdot[j])
}

/// A command moving the wrist and the fingers (finger velocity rad/s, positive closes).
pub fn command(cell: &Cell, v: Vector3<f64>, yaw_rate: f64, finger_velocity: f64) -> CellCommand {
    CellCommand {
        joint_velocity: joint_velocities(cell, v, yaw_rate),
        joint_mode: CommandMode::Velocity,
        gripper: GripperCommand { velocity: finger_velocity, force_limit: 20.0, mode: CommandMode::Velocity },
    }
}

/// Moves the pinch point to `target` at up to `speed`, turning towards `yaw` (gripper x axis
/// angle in the world x–y plane), with the fingers moving at `finger_velocity`. Returns ticks used.
pub fn move_to(
    cell: &mut Cell,
    target: Vector3<f64>,
    yaw: Option<f64>,
    speed: f64,
    finger_velocity: f64,
    max_ticks: u32,
) -> u32 {
    for tick in 0..max_ticks {
        let pinch = cell.pinch_pose();
        let error = target - pinch.translation.vector;
        let yaw_error = yaw.map_or(0.0, |y| wrap(y - gripper_yaw(&pinch)));
        if error.norm() < 2e-4 && yaw_error.abs() < 2e-3 {
            return tick;
        }
        let v = if error.norm() > speed * 0.05 { error.normalize() * speed } else { error / 0.05 };
        let w = (yaw_error / 0.05).clamp(-0.5, 0.5);
        let c = command(cell, v, w, finger_velocity);
        cell.apply(&c);
        cell.step_tick();
    }
    max_ticks
}

/// Holds everything but the fingers for `ticks` ticks.
pub fn fingers_only(cell: &mut Cell, finger_velocity: f64, ticks: u32) {
    for _ in 0..ticks {
        let c = command(cell, Vector3::zeros(), 0.0, finger_velocity);
        cell.apply(&c);
        cell.step_tick();
    }
}

/// The largest angle (rad) between either finger's rotation and the palm's.
pub fn finger_twist(cell: &Cell) -> f64 {
    let palm = cell.part_pose(Part::Palm).rotation;
    (0..2).map(|k| cell.part_pose(Part::Finger(k)).rotation.angle_to(&palm)).fold(0.0, f64::max)
}

/// Turns the wrist's last two joints at 0.5 and 1 rad/s for `ticks` ticks, the fingers closing
/// (holding whatever they hold). Returns the largest finger twist ([`finger_twist`]) at the end
/// of any tick.
pub fn turn_wrist(cell: &mut Cell, ticks: u32) -> f64 {
    let mut joint_velocity = [0.0; JOINTS];
    joint_velocity[JOINTS - 2] = 0.5;
    joint_velocity[JOINTS - 1] = 1.0;
    let gripper = GripperCommand { velocity: 1.0, force_limit: 20.0, mode: CommandMode::Velocity };
    let mut worst: f64 = 0.0;
    for _ in 0..ticks {
        cell.apply(&CellCommand { joint_velocity, joint_mode: CommandMode::Velocity, gripper });
        cell.step_tick();
        worst = worst.max(finger_twist(cell));
    }
    worst
}

/// The gripper's yaw: the angle of its x axis in the world x–y plane.
pub fn gripper_yaw(pinch: &Isometry3<f64>) -> f64 {
    let x = pinch.rotation * Vector3::x();
    x.y.atan2(x.x)
}

pub fn wrap(a: f64) -> f64 {
    (a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
}

/// A peg lying (+z face up) at the basket's centre with its long axis along world +y.
pub fn peg_along_y(floor: [f64; 3]) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(floor[0], floor[1], floor[2] + 0.0101),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2),
    )
}
