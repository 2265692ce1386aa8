//! The CAN map: round trips of every frame type, hostile raw frames, lengths and reserved bits.

use proptest::prelude::*;
use protocol::Error;
use protocol::can::*;
use protocol::link::OrientationRequest;

fn joint() -> impl Strategy<Value = JointIndex> {
    (0u8..7).prop_map(|i| JointIndex::new(i).unwrap())
}

fn status() -> impl Strategy<Value = Status> {
    (any::<bool>(), any::<bool>(), any::<bool>()).prop_map(|(fault, saturated, enabled)| Status {
        fault,
        saturated,
        enabled,
    })
}

fn mode() -> impl Strategy<Value = CommandMode> {
    prop_oneof![Just(CommandMode::Hold), Just(CommandMode::Velocity)]
}

fn node() -> impl Strategy<Value = Node> {
    prop_oneof![
        joint().prop_map(Node::Joint),
        Just(Node::Gripper),
        Just(Node::WristSensor),
        Just(Node::PegTracker),
        Just(Node::Cell),
        Just(Node::Controller),
    ]
}

fn unit_quaternion() -> impl Strategy<Value = [f64; 4]> {
    prop::array::uniform4(-1.0f64..1.0)
        .prop_filter("non-degenerate", |q| q.iter().map(|c| c * c).sum::<f64>() > 1e-3)
        .prop_map(|q| {
            let n = q.iter().map(|c| c * c).sum::<f64>().sqrt();
            q.map(|c| c / n)
        })
}

/// Frames whose values lie inside their field ranges.
fn frame() -> impl Strategy<Value = Frame> {
    let v3 = |r: f64| prop::array::uniform3(-r..r);
    prop_oneof![
        any::<u32>().prop_map(|tick| Frame::Sync { tick }),
        (
            any::<u32>(),
            prop_oneof![
                Just(OrientationRequest::Random),
                Just(OrientationRequest::Right),
                Just(OrientationRequest::Wrong)
            ],
            any::<u8>()
        )
            .prop_map(|(seed, orientation, sequence)| Frame::CellReset { seed, orientation, sequence }),
        (any::<u32>(), any::<u8>(), any::<bool>()).prop_map(|(seed, sequence, ok)| Frame::CellResetDone {
            seed,
            sequence,
            ok
        }),
        (node(), any::<u16>(), any::<u8>()).prop_map(|(node, code, register)| Frame::Emergency {
            node,
            code,
            register
        }),
        (joint(), -2000.0f64..2000.0, -6.5f64..6.5, any::<u8>(), status()).prop_map(
            |(joint, position, velocity, tick, status)| Frame::JointState { joint, position, velocity, tick, status }
        ),
        (joint(), -320.0f64..320.0, any::<u8>(), status())
            .prop_map(|(joint, torque, tick, status)| Frame::JointTorque { joint, torque, tick, status }),
        (0.0f64..0.8, -3.0f64..3.0, 0u8..=255, any::<bool>(), any::<bool>(), any::<bool>(), any::<u8>()).prop_map(
            |(angle, velocity, force, object_detected, moving, fault, tick)| Frame::Gripper {
                state: GripperState { angle, velocity, force: f64::from(force), object_detected, moving, fault },
                tick,
            }
        ),
        (v3(300.0), any::<u8>(), status()).prop_map(|(force, tick, status)| Frame::WristForce { force, tick, status }),
        (v3(30.0), any::<u8>(), status()).prop_map(|(torque, tick, status)| Frame::WristTorque {
            torque,
            tick,
            status
        }),
        (v3(1.6), any::<u8>(), any::<bool>()).prop_map(|(position, tick, tracked)| Frame::PegPosition {
            position,
            tick,
            tracked
        }),
        (unit_quaternion(), any::<u8>(), any::<bool>())
            .prop_map(|(orientation, tick, tracked)| Frame::PegOrientation { orientation, tick, tracked }),
        (joint(), -5.0f64..5.0, any::<u8>(), mode()).prop_map(|(joint, velocity, tick, mode)| Frame::JointCommand {
            joint,
            velocity,
            tick,
            mode
        }),
        (-3.0f64..3.0, 0u8..=255, any::<u8>(), mode()).prop_map(|(velocity, force, tick, mode)| {
            Frame::GripperCommand { velocity, force_limit: f64::from(force), tick, mode }
        }),
        (
            node(),
            prop_oneof![
                Just(NmtState::BootUp),
                Just(NmtState::Stopped),
                Just(NmtState::Operational),
                Just(NmtState::PreOperational)
            ]
        )
            .prop_map(|(node, state)| Frame::Heartbeat { node, state }),
    ]
}

/// The resolution of each field of a frame (half a count is the worst rounding error).
fn close(a: &Frame, b: &Frame) -> bool {
    let near = |x: f64, y: f64, res: f64| (x - y).abs() <= res / 2.0 + 1e-12;
    let near3 = |x: &[f64; 3], y: &[f64; 3], res: f64| x.iter().zip(y).all(|(p, q)| near(*p, *q, res));
    match (a, b) {
        (
            Frame::JointState { position: p, velocity: v, joint: j, tick: t, status: s },
            Frame::JointState { position: p2, velocity: v2, joint: j2, tick: t2, status: s2 },
        ) => near(*p, *p2, 1e-6) && near(*v, *v2, 2e-4) && j == j2 && t == t2 && s == s2,
        (
            Frame::JointTorque { torque: a1, joint: j, tick: t, status: s },
            Frame::JointTorque { torque: a2, joint: j2, tick: t2, status: s2 },
        ) => near(*a1, *a2, 0.01) && j == j2 && t == t2 && s == s2,
        (Frame::Gripper { state: s, tick: t }, Frame::Gripper { state: s2, tick: t2 }) => {
            near(s.angle, s2.angle, 1e-4)
                && near(s.velocity, s2.velocity, 1e-3)
                && s.force == s2.force
                && s.object_detected == s2.object_detected
                && s.moving == s2.moving
                && s.fault == s2.fault
                && t == t2
        }
        (Frame::WristForce { force: f, tick: t, status: s }, Frame::WristForce { force: f2, tick: t2, status: s2 }) => {
            near3(f, f2, 0.01) && t == t2 && s == s2
        }
        (
            Frame::WristTorque { torque: f, tick: t, status: s },
            Frame::WristTorque { torque: f2, tick: t2, status: s2 },
        ) => near3(f, f2, 0.001) && t == t2 && s == s2,
        (
            Frame::PegPosition { position: p, tick: t, tracked: k },
            Frame::PegPosition { position: p2, tick: t2, tracked: k2 },
        ) => near3(p, p2, 5e-5) && t == t2 && k == k2,
        (
            Frame::PegOrientation { orientation: q, tick: t, tracked: k },
            Frame::PegOrientation { orientation: q2, tick: t2, tracked: k2 },
        ) => {
            // q and −q are the same rotation.
            let dot: f64 = q.iter().zip(q2).map(|(x, y)| x * y).sum();
            dot.abs() > 1.0 - 1e-8 && t == t2 && k == k2
        }
        (
            Frame::JointCommand { velocity: v, joint: j, tick: t, mode: m },
            Frame::JointCommand { velocity: v2, joint: j2, tick: t2, mode: m2 },
        ) => near(*v, *v2, 1e-6) && j == j2 && t == t2 && m == m2,
        (
            Frame::GripperCommand { velocity: v, force_limit: f, tick: t, mode: m },
            Frame::GripperCommand { velocity: v2, force_limit: f2, tick: t2, mode: m2 },
        ) => near(*v, *v2, 1e-3) && f == f2 && t == t2 && m == m2,
        _ => a == b,
    }
}

#[test]
fn a_near_tie_of_the_largest_quaternion_components_re_encodes_to_the_same_bytes() {
    // Found by the round-trip property in CI: omitting the component of largest magnitude
    // (−0.61951527) rebuilt it as just smaller than the one sent (0.61950674), and the decoded
    // orientation re-encoded with the other one omitted.
    let f = Frame::PegOrientation {
        orientation: [0.48209151038540904, 0.0, 0.6195067438418402, -0.6195152701498127],
        tick: 0,
        tracked: false,
    };
    let raw = f.encode().unwrap();
    let back = Frame::decode(&raw).unwrap();
    assert!(close(&f, &back), "{f:?} came back as {back:?}");
    assert_eq!(back.encode().unwrap(), raw);
}

proptest! {
    #[test]
    fn every_frame_type_roundtrips(f in frame()) {
        let raw = f.encode().unwrap();
        prop_assert_eq!(raw.id, f.id());
        prop_assert!(raw.len <= 8);
        let back = Frame::decode(&raw).unwrap();
        prop_assert!(close(&f, &back), "{:?} came back as {:?}", f, back);
        // Decoded values are exactly representable: a second round trip is lossless.
        prop_assert_eq!(back.encode().unwrap(), raw);
    }

    #[test]
    fn random_raw_frames_never_panic_and_decode_canonically(id in 0u16..0x800, len in 0u8..=8, data in any::<[u8; 8]>()) {
        let raw = RawFrame::new(id, &data[..usize::from(len)]).unwrap();
        if let Ok(frame) = Frame::decode(&raw) {
            let again = frame.encode().unwrap();
            if matches!(frame, Frame::PegOrientation { .. }) {
                prop_assert!(close(&frame, &Frame::decode(&again).unwrap()));
            } else {
                prop_assert_eq!(again, raw);
            }
        }
    }

    #[test]
    fn hostile_raw_structs_are_errors(id in any::<u16>(), len in any::<u8>(), data in any::<[u8; 8]>()) {
        // Fields of a RawFrame are public; a decoder must cope with any of them.
        let raw = RawFrame { id, len, data };
        let r = Frame::decode(&raw);
        if id > MAX_STANDARD_ID { prop_assert_eq!(r, Err(Error::InvalidCanId(id))); }
        if len > 8 { prop_assert!(r.is_err()); }
    }

    #[test]
    fn truncated_and_oversized_frames_are_errors(f in frame(), extra in 1u8..=8) {
        let raw = f.encode().unwrap();
        for len in 0..raw.len {
            let short = RawFrame { len, data: { let mut d = raw.data; d[usize::from(len)..].fill(0); d }, ..raw };
            let is_length_error = matches!(Frame::decode(&short), Err(Error::CanLength { .. }));
            prop_assert!(is_length_error);
        }
        let longer = raw.len + extra;
        if longer <= 8 {
            let is_length_error = matches!(Frame::decode(&RawFrame { len: longer, ..raw }), Err(Error::CanLength { .. }));
            prop_assert!(is_length_error);
        }
    }

    #[test]
    fn flipped_id_bits_never_alias_silently(f in frame(), bit in 0u32..11) {
        let mut raw = f.encode().unwrap();
        raw.id ^= 1 << bit;
        if let Ok(g) = Frame::decode(&raw) {
            prop_assert_eq!(g.id(), raw.id);
        }
    }

    #[test]
    fn nan_and_infinity_are_refused(j in joint(), bad in prop_oneof![Just(f64::NAN), Just(f64::INFINITY), Just(f64::NEG_INFINITY)]) {
        let frames = [
            Frame::JointState { joint: j, position: bad, velocity: 0.0, tick: 0, status: Status::default() },
            Frame::JointTorque { joint: j, torque: bad, tick: 0, status: Status::default() },
            Frame::WristForce { force: [0.0, bad, 0.0], tick: 0, status: Status::default() },
            Frame::PegPosition { position: [bad, 0.0, 0.0], tick: 0, tracked: true },
            Frame::PegOrientation { orientation: [1.0, 0.0, bad, 0.0], tick: 0, tracked: true },
            Frame::JointCommand { joint: j, velocity: bad, tick: 0, mode: CommandMode::Velocity },
            Frame::GripperCommand { velocity: 0.0, force_limit: bad, tick: 0, mode: CommandMode::Velocity },
        ];
        for f in frames {
            let refused = matches!(f.encode(), Err(Error::NotFinite(_)));
            prop_assert!(refused, "{:?}", f);
        }
    }
}

#[test]
fn reserved_bits_and_codes_are_errors() {
    let j = JointIndex::new(2).unwrap();
    let state = Frame::JointState { joint: j, position: 0.1, velocity: 0.0, tick: 1, status: Status::default() }
        .encode()
        .unwrap();
    let mut bad = state;
    bad.data[7] = 0x08;
    assert_eq!(Frame::decode(&bad), Err(Error::InvalidField("status")));

    let cmd = Frame::JointCommand { joint: j, velocity: 0.1, tick: 1, mode: CommandMode::Velocity }.encode().unwrap();
    let mut bad = cmd;
    bad.data[5] = 2;
    assert_eq!(Frame::decode(&bad), Err(Error::InvalidField("mode")));
    let mut bad = cmd;
    bad.data[7] = 1; // past len
    assert_eq!(Frame::decode(&bad), Err(Error::InvalidField("bytes past len")));

    let reset = Frame::CellReset { seed: 1, orientation: OrientationRequest::Wrong, sequence: 0 }.encode().unwrap();
    let mut bad = reset;
    bad.data[4] = 9;
    assert_eq!(Frame::decode(&bad), Err(Error::InvalidField("orientation")));

    let hb = RawFrame::new(0x708, &[3]).unwrap();
    assert_eq!(Frame::decode(&hb), Err(Error::InvalidField("nmt state")));
    assert_eq!(Frame::decode(&RawFrame::new(0x70C, &[5]).unwrap()), Err(Error::UnknownCanId(0x70C)));
    assert_eq!(Frame::decode(&RawFrame::new(0x300, &[]).unwrap()), Err(Error::UnknownCanId(0x300)));
    assert_eq!(RawFrame::new(0x800, &[]), Err(Error::InvalidCanId(0x800)));
}

#[test]
fn ids_follow_the_documented_map() {
    let j = |i| JointIndex::new(i).unwrap();
    let s = Status::default();
    assert_eq!(Frame::Sync { tick: 0 }.id(), 0x080);
    assert_eq!(Frame::JointState { joint: j(0), position: 0.0, velocity: 0.0, tick: 0, status: s }.id(), 0x181);
    assert_eq!(Frame::JointTorque { joint: j(6), torque: 0.0, tick: 0, status: s }.id(), 0x287);
    assert_eq!(Frame::Gripper { state: GripperState::default(), tick: 0 }.id(), 0x188);
    assert_eq!(Frame::WristForce { force: [0.0; 3], tick: 0, status: s }.id(), 0x189);
    assert_eq!(Frame::WristTorque { torque: [0.0; 3], tick: 0, status: s }.id(), 0x289);
    assert_eq!(Frame::PegPosition { position: [0.0; 3], tick: 0, tracked: true }.id(), 0x18A);
    assert_eq!(Frame::PegOrientation { orientation: [1.0, 0.0, 0.0, 0.0], tick: 0, tracked: true }.id(), 0x28A);
    assert_eq!(Frame::JointCommand { joint: j(3), velocity: 0.0, tick: 0, mode: CommandMode::Hold }.id(), 0x204);
    assert_eq!(
        Frame::GripperCommand { velocity: 0.0, force_limit: 50.0, tick: 0, mode: CommandMode::Hold }.id(),
        0x208
    );
    assert_eq!(Frame::Heartbeat { node: Node::Controller, state: NmtState::Operational }.id(), 0x77F);
    assert_eq!(Frame::Emergency { node: Node::Gripper, code: 0x1000, register: 1 }.id(), 0x088);
    assert_eq!(Frame::CellReset { seed: 0, orientation: OrientationRequest::Random, sequence: 0 }.id(), 0x010);
    // The FT300's own fixed point: 0.01 N and 0.001 N·m per count.
    let raw = Frame::WristForce { force: [1.0, -2.5, 15.0], tick: 7, status: s }.encode().unwrap();
    assert_eq!(&raw.data[..6], &[100, 0, 0x06, 0xFF, 0xDC, 0x05]);
    for i in 1..=11u8 {
        assert_eq!(Node::from_id(i).map(Node::id), Some(i));
    }
}
