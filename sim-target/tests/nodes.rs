//! The cell's CAN nodes: reset handshake, the state frames answering SYNC in bus order, commands
//! reaching the drives, and the drives' own watchdog.

mod common;

use protocol::bus::{CanBus, InProcessBus, Side};
use protocol::can::{CommandMode, Frame, JointIndex, Node};
use protocol::link::OrientationRequest;
use sim_target::nodes::CellNodes;

fn drain(bus: &mut InProcessBus<256>) -> Vec<Frame> {
    let mut c = bus.endpoint(Side::Controller);
    std::iter::from_fn(|| c.try_recv().unwrap()).map(|raw| Frame::decode(&raw).unwrap()).collect()
}

fn send(bus: &mut InProcessBus<256>, frames: &[Frame]) {
    let mut c = bus.endpoint(Side::Controller);
    for f in frames {
        c.send(&f.encode().unwrap()).unwrap();
    }
}

fn commands(velocity: f64, tick: u8) -> Vec<Frame> {
    let mut v: Vec<Frame> = JointIndex::all()
        .map(|joint| Frame::JointCommand {
            joint,
            velocity: if joint.get() == 0 { velocity } else { 0.0 },
            tick,
            mode: CommandMode::Velocity,
        })
        .collect();
    v.push(Frame::GripperCommand { velocity: 0.0, force_limit: 40.0, tick, mode: CommandMode::Velocity });
    v
}

#[test]
fn reset_sync_commands_and_the_drives_watchdog() {
    let mut nodes = CellNodes::new(common::cell());
    let mut bus = InProcessBus::<256>::new();
    send(
        &mut bus,
        &[Frame::CellReset { seed: 5, orientation: OrientationRequest::Wrong, sequence: 9 }, Frame::Sync { tick: 20 }],
    );
    let events = nodes.process(&mut bus.endpoint(Side::Robot)).unwrap();
    assert_eq!((events.resets, events.syncs), (1, 1));
    assert_eq!(nodes.cell().tip_orientation(), sim_target::TipOrientation::Wrong);
    let frames = drain(&mut bus);
    assert_eq!(frames[0], Frame::CellResetDone { seed: 5, sequence: 9, ok: true });
    // State frames in bus order, all tagged with the tick, then heartbeats (tick 20).
    let senders: Vec<Node> = frames[1..].iter().map(Frame::sender).collect();
    let mut expected: Vec<Node> = JointIndex::all().flat_map(|j| [Node::Joint(j), Node::Joint(j)]).collect();
    expected.extend([Node::Gripper, Node::WristSensor, Node::WristSensor, Node::PegTracker, Node::PegTracker]);
    assert_eq!(&senders[..expected.len()], &expected[..]);
    assert!(frames[1..=expected.len()].iter().all(|f| match f {
        Frame::JointState { tick, .. } | Frame::JointTorque { tick, .. } | Frame::Gripper { tick, .. } => *tick == 20,
        Frame::WristForce { tick, .. } | Frame::WristTorque { tick, .. } => *tick == 20,
        Frame::PegPosition { tick, .. } | Frame::PegOrientation { tick, .. } => *tick == 20,
        _ => false,
    }));
    assert_eq!(frames.iter().filter(|f| matches!(f, Frame::Heartbeat { .. })).count(), 11);
    let peg = nodes.cell().peg_pose().translation.vector;
    let reported = frames
        .iter()
        .find_map(|f| if let Frame::PegPosition { position, .. } = f { Some(*position) } else { None })
        .unwrap();
    assert!((reported[0] - peg.x).abs() < 5e-5 && (reported[2] - peg.z).abs() < 5e-5);

    // Commands move joint 0 while they keep coming.
    let q0 = nodes.cell().joint_positions()[0];
    for tick in 21..31u32 {
        send(&mut bus, &[Frame::Sync { tick }]);
        send(&mut bus, &commands(0.2, tick as u8));
        nodes.process(&mut bus.endpoint(Side::Robot)).unwrap();
        drain(&mut bus);
        nodes.step_tick();
    }
    let q1 = nodes.cell().joint_positions()[0];
    assert!((q1 - q0 - 0.2 * 0.5).abs() < 0.02, "joint 0 moved {}", q1 - q0);

    // SYNCs without commands: after the timeout the drives stop on their own.
    for tick in 31..40u32 {
        send(&mut bus, &[Frame::Sync { tick }]);
        nodes.process(&mut bus.endpoint(Side::Robot)).unwrap();
        drain(&mut bus);
        nodes.step_tick();
    }
    let q2 = nodes.cell().joint_positions()[0];
    let state = nodes.cell_mut().state();
    assert!(state.joints[0].velocity.abs() < 1e-9, "still moving at {}", state.joints[0].velocity);
    assert!(q2 - q1 < 0.2 * 0.05 * 4.0, "kept moving for {} rad", q2 - q1);
}
