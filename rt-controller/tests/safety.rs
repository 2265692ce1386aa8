//! The safety monitor through the tick: wrench limits at 14.9 vs 15.1 N on every axis and sign,
//! absurd actions, missed actions and the watchdog, stale and faulted bus nodes, determinism.

mod common;

use protocol::can::{CommandMode, Frame, JointIndex, Node, Status};
use protocol::link::{EndReason, FaultSource, Tag};
use rt_controller::action::Rejection;
use rt_controller::config::START_POSTURE;
use rt_controller::controller::HoldReason;
use rt_controller::robot::Joints;
use rt_controller::{ControllerConfig, TickInput};

const MOVE: [f32; 5] = [0.02, 0.0, 0.0, 0.1, 0.2];

fn start() -> (rt_controller::Controller, Joints) {
    let mut c = common::controller(ControllerConfig::default());
    c.start_episode(3);
    (c, Joints::from(START_POSTURE))
}

#[test]
fn wrench_limit_on_every_axis_and_sign() {
    for axis in 0..6 {
        for sign in [1.0, -1.0] {
            let (limit, force_axis) = if axis < 3 { (15.0, true) } else { (2.0, false) };
            for (value, should_stop) in [(limit - 0.1, false), (limit + 0.1, true)] {
                let (mut c, q) = start();
                let mut wrench = [[0.0; 3]; 2];
                wrench[usize::from(!force_axis)][axis % 3] = sign * value;
                let out = common::tick_with(&mut c, common::snapshot(0, &q, wrench[0], wrench[1]), Some(MOVE));
                if should_stop {
                    let end = out.end.expect("episode ends");
                    assert_eq!(end.reason, EndReason::WrenchLimit);
                    assert_eq!(end.tag, Tag { episode: 3, tick: 0 });
                    assert_eq!(out.joint_velocity, [0.0; 7]);
                    assert_eq!(out.mode, CommandMode::Hold);
                    assert!(c.running().is_none());
                } else {
                    assert!(out.end.is_none(), "stopped at {value} on axis {axis}");
                    assert_eq!(out.mode, CommandMode::Velocity);
                    assert!(out.joint_velocity.iter().any(|v| v.abs() > 1e-4));
                }
            }
        }
    }
}

#[test]
fn non_finite_and_absurd_actions_are_held_and_counted() {
    let (mut c, q) = start();
    let bad = [f32::NAN, f32::INFINITY, f32::NEG_INFINITY, 1e30];
    for (tick, value) in bad.iter().enumerate() {
        let mut a = MOVE;
        a[tick % 5] = *value;
        let out = common::tick_with(&mut c, common::snapshot(tick as u32, &q, [0.0; 3], [0.0; 3]), Some(a));
        let expected = if value.is_finite() { Rejection::Absurd } else { Rejection::NotFinite };
        assert_eq!(out.hold, Some(HoldReason::Rejected(expected)));
        assert_eq!(out.joint_velocity, [0.0; 7]);
        assert_eq!(out.finger_velocity, 0.0);
        assert!(out.end.is_none());
        // The observation reports what was executed: nothing.
        let next = c.observe(&common::snapshot(tick as u32 + 1, &q, [0.0; 3], [0.0; 3])).unwrap();
        assert_eq!(next.observation.last_action.to_array(), [0.0; 5]);
    }
    let out = common::tick_with(&mut c, common::snapshot(4, &q, [0.0; 3], [0.0; 3]), Some(MOVE));
    assert!(out.hold.is_none());
    let stop = c.tick(&TickInput {
        bus: common::snapshot(5, &q, [0.0; 3], [0.0; 3]),
        action: None,
        stale_actions: 0,
        stop: true,
    });
    let end = stop.end.unwrap();
    assert_eq!(end.reason, EndReason::Stopped);
    assert_eq!(end.counters.actions_rejected, 4);
}

#[test]
fn missed_actions_hold_then_the_watchdog_ends_the_episode() {
    let config = ControllerConfig::default();
    let k = config.safety.watchdog_ticks;
    let (mut c, q) = start();
    assert!(common::tick_with(&mut c, common::snapshot(0, &q, [0.0; 3], [0.0; 3]), Some(MOVE)).hold.is_none());
    for tick in 1..k {
        let out = common::tick_with(&mut c, common::snapshot(tick, &q, [0.0; 3], [0.0; 3]), None);
        assert_eq!(out.hold, Some(HoldReason::MissingAction), "tick {tick}");
        assert_eq!(out.joint_velocity, [0.0; 7]);
        assert!(out.end.is_none());
    }
    // An action for the wrong tick is stale: it counts as missing too.
    let bus = common::snapshot(k, &q, [0.0; 3], [0.0; 3]);
    let late = common::action_msg(Tag { episode: 3, tick: k - 1 }, MOVE);
    let out = c.tick(&TickInput { bus, action: Some(late), stale_actions: 0, stop: false });
    let end = out.end.expect("watchdog");
    assert_eq!(end.reason, EndReason::Watchdog);
    assert_eq!(end.counters.actions_missed, k);
    assert_eq!(end.counters.actions_stale, 1);
    assert_eq!(out.joint_velocity, [0.0; 7]);

    // A valid action now and then resets the count: no watchdog however long it runs.
    let (mut c, q) = start();
    for tick in 0..3 * k {
        let action = (tick % (k - 1) == 0).then_some(MOVE);
        let out = common::tick_with(&mut c, common::snapshot(tick, &q, [0.0; 3], [0.0; 3]), action);
        assert!(out.end.is_none(), "tick {tick}");
    }
}

#[test]
fn stale_node_holds_then_faults() {
    let stale_ticks = ControllerConfig::default().safety.stale_ticks;
    let (mut c, q) = start();
    for tick in 0..stale_ticks {
        // Every node reports on time except joint 3, whose frame carries the previous tick.
        let j = JointIndex::new(3).unwrap();
        let late = tick.wrapping_sub(1) as u8;
        let mut bus = rt_controller::bus_state::BusSnapshot::default();
        bus.begin_tick(tick);
        for f in frames_without_joint3(tick, &q) {
            bus.absorb(&f);
        }
        bus.absorb(&Frame::JointState {
            joint: j,
            position: q[3],
            velocity: 0.0,
            tick: late,
            status: Status::default(),
        });
        assert!(!bus.is_fresh(Node::Joint(j)));
        assert_eq!(bus.missing().collect::<Vec<_>>(), vec![Node::Joint(j)]);
        assert_eq!(bus.off_tick_frames, 1);
        let out = common::tick_with(&mut c, bus, Some(MOVE));
        if tick + 1 < stale_ticks {
            assert_eq!(out.hold, Some(HoldReason::BusIncomplete));
            assert_eq!(out.joint_velocity, [0.0; 7]);
            assert!(out.end.is_none());
        } else {
            let end = out.end.expect("fault stop");
            assert_eq!(end.reason, EndReason::Fault(FaultSource::StaleNode(4)));
            assert_eq!(end.counters.bus_stale_ticks, stale_ticks - 1);
        }
    }
}

/// A healthy tick's frames, less joint 3's.
fn frames_without_joint3(tick: u32, q: &Joints) -> Vec<Frame> {
    let joint3 = |j: &JointIndex| j.get() == 3;
    common::tick_frames(tick, q, &Joints::zeros(), [0.0; 3], [0.0; 3])
        .into_iter()
        .filter(|f| !matches!(f, Frame::JointState { joint, .. } | Frame::JointTorque { joint, .. } if joint3(joint)))
        .collect()
}

#[test]
fn emergencies_and_fault_bits_stop_at_once() {
    let (mut c, q) = start();
    let mut bus = common::snapshot(0, &q, [0.0; 3], [0.0; 3]);
    bus.absorb(&Frame::Emergency { node: Node::Gripper, code: 0x5000, register: 1 });
    let out = common::tick_with(&mut c, bus, Some(MOVE));
    assert_eq!(out.end.unwrap().reason, EndReason::Fault(FaultSource::NodeEmergency(8)));
    assert_eq!(out.joint_velocity, [0.0; 7]);

    let (mut c, q) = start();
    let mut bus = common::snapshot(0, &q, [0.0; 3], [0.0; 3]);
    bus.joints[5].status.fault = true;
    let out = common::tick_with(&mut c, bus, Some(MOVE));
    assert_eq!(out.end.unwrap().reason, EndReason::Fault(FaultSource::NodeEmergency(6)));
}

#[test]
fn episode_ends_after_its_steps_and_then_holds() {
    let config = ControllerConfig { episode_ticks: 5, ..ControllerConfig::default() };
    let mut c = common::controller(config);
    c.start_episode(9);
    let q = Joints::from(START_POSTURE);
    for tick in 0..5 {
        assert!(common::tick_with(&mut c, common::snapshot(tick, &q, [0.0; 3], [0.0; 3]), Some(MOVE)).end.is_none());
    }
    let out = common::tick_with(&mut c, common::snapshot(5, &q, [0.0; 3], [0.0; 3]), Some(MOVE));
    assert_eq!(out.end.unwrap().reason, EndReason::Steps);
    assert_eq!(out.end.unwrap().tag.tick, 5);
    let idle = c.tick(&TickInput {
        bus: common::snapshot(6, &q, [0.0; 3], [0.0; 3]),
        action: None,
        stale_actions: 0,
        stop: false,
    });
    assert_eq!(idle.hold, Some(HoldReason::Stopped));
    assert!(c.observe(&common::snapshot(6, &q, [0.0; 3], [0.0; 3])).is_none());
}

#[test]
fn same_inputs_give_bit_identical_outputs() {
    let mut rng = 0x9e37_79b9_7f4a_7c15u64;
    let mut next = || {
        rng ^= rng << 13;
        rng ^= rng >> 7;
        rng ^= rng << 17;
        (rng >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
    };
    // Record an input sequence from one closed-loop run with random actions and noisy sensing.
    let mut recorder = common::controller(ControllerConfig::default());
    recorder.start_episode(1);
    let mut q = Joints::from(START_POSTURE);
    let mut inputs = Vec::new();
    let mut outputs = Vec::new();
    for tick in 0..400 {
        let bus = common::snapshot(tick, &q, [next() * 5.0, next() * 5.0, next() * 5.0], [0.0; 3]);
        let tag = recorder.observe(&bus).unwrap().tag;
        let a = [0.06 * next() as f32, 0.06 * next() as f32, 0.06 * next() as f32, next() as f32, next() as f32];
        let action = (tick % 17 != 5).then(|| common::action_msg(tag, a));
        let input = TickInput { bus, action, stale_actions: 0, stop: false };
        let out = recorder.tick(&input);
        common::integrate(&mut q, &out, 0.05);
        inputs.push(input);
        outputs.push(out);
    }
    // Replayed twice; the second time warmed up before the episode and again mid-episode, which
    // must change nothing.
    for warmed in [false, true] {
        let mut replay = common::controller(ControllerConfig::default());
        if warmed {
            replay.warm_up();
        }
        replay.start_episode(1);
        for (k, (input, expected)) in inputs.iter().zip(&outputs).enumerate() {
            if warmed && k == 100 {
                replay.warm_up();
            }
            let obs = replay.observe(&input.bus).unwrap();
            assert_eq!(obs.tag.tick as usize, k);
            let out = replay.tick(input);
            assert_eq!(format!("{out:?}"), format!("{expected:?}"));
            for (a, b) in out.joint_velocity.iter().zip(expected.joint_velocity) {
                assert_eq!(a.to_bits(), b.to_bits());
            }
        }
    }
}
