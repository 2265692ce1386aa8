//! Helpers shared by the controller's integration tests: a kinematic stand-in for the arm that
//! turns joint positions into the bus frames a real cell would send.
#![allow(dead_code)]

use protocol::can::{Frame, GripperState, JointIndex, Status};
use protocol::link::{Action, ActionMsg, Tag};
use rt_controller::bus_state::BusSnapshot;
use rt_controller::robot::{JOINTS, Joints};
use rt_controller::{Controller, ControllerConfig, RobotModel, TickInput, TickOutput};

/// The frames a healthy cell sends for tick `tick`: every joint at `q` moving at `qdot`, the
/// gripper at rest, the given wrist wrench and a tracked peg on the table.
pub fn tick_frames(tick: u32, q: &Joints, qdot: &Joints, force: [f64; 3], torque: [f64; 3]) -> Vec<Frame> {
    let t = tick as u8;
    let ok = Status { enabled: true, ..Status::default() };
    let mut frames = Vec::new();
    for j in JointIndex::all() {
        frames.push(Frame::JointState { joint: j, position: q[j.get()], velocity: qdot[j.get()], tick: t, status: ok });
        frames.push(Frame::JointTorque { joint: j, torque: 0.0, tick: t, status: ok });
    }
    frames.push(Frame::Gripper { state: GripperState::default(), tick: t });
    frames.push(Frame::WristForce { force, tick: t, status: ok });
    frames.push(Frame::WristTorque { torque, tick: t, status: ok });
    frames.push(Frame::PegPosition { position: [0.62, 0.0, 0.08], tick: t, tracked: true });
    frames.push(Frame::PegOrientation { orientation: [1.0, 0.0, 0.0, 0.0], tick: t, tracked: true });
    frames
}

/// A snapshot of tick `tick` built the way the runner builds it: from encoded and decoded frames.
pub fn snapshot(tick: u32, q: &Joints, force: [f64; 3], torque: [f64; 3]) -> BusSnapshot {
    let frames = tick_frames(tick, q, &Joints::zeros(), force, torque);
    let mut snap = BusSnapshot::default();
    snap.begin_tick(tick);
    for f in frames {
        snap.absorb(&Frame::decode(&f.encode().unwrap()).unwrap());
    }
    assert!(snap.complete());
    snap
}

pub fn controller(config: ControllerConfig) -> Controller {
    Controller::new(config, RobotModel::sawyer_2f85().unwrap()).unwrap()
}

pub fn action_msg(tag: Tag, a: [f32; 5]) -> ActionMsg {
    ActionMsg { tag, action: Action::from_array(a) }
}

/// One tick with the given action for this tick's observation.
pub fn tick_with(c: &mut Controller, bus: BusSnapshot, action: Option<[f32; 5]>) -> TickOutput {
    let tag = c.observe(&bus).expect("episode running").tag;
    let input = TickInput { bus, action: action.map(|a| action_msg(tag, a)), stale_actions: 0, stop: false };
    c.tick(&input)
}

/// Integrates the commanded joint velocities as an ideal arm would over one tick.
pub fn integrate(q: &mut Joints, out: &TickOutput, dt: f64) {
    for i in 0..JOINTS {
        q[i] += out.joint_velocity[i] * dt;
    }
}
