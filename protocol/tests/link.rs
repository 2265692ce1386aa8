//! Learner-link messages and their stream framing: round trips, worst-case sizes, hostile input.

use proptest::prelude::*;
use protocol::Error;
use protocol::framing::{FrameDecoder, encode_frame};
use protocol::link::*;

fn f32s<const N: usize>() -> impl Strategy<Value = [f32; N]> {
    prop::array::uniform(any::<f32>())
}

fn tag() -> impl Strategy<Value = Tag> {
    (any::<u32>(), any::<u32>()).prop_map(|(episode, tick)| Tag { episode, tick })
}

fn pose() -> impl Strategy<Value = Pose> {
    (f32s::<3>(), f32s::<4>()).prop_map(|(position, orientation)| Pose { position, orientation })
}

fn action() -> impl Strategy<Value = Action> {
    f32s::<5>().prop_map(Action::from_array)
}

fn orientation() -> impl Strategy<Value = OrientationRequest> {
    prop_oneof![Just(OrientationRequest::Random), Just(OrientationRequest::Right), Just(OrientationRequest::Wrong)]
}

fn observation() -> impl Strategy<Value = Observation> {
    (
        (f32s::<7>(), f32s::<7>(), f32s::<7>(), f32s::<3>(), f32s::<3>()),
        (pose(), any::<f32>(), any::<f32>(), any::<bool>(), pose(), pose(), action()),
    )
        .prop_map(|((jp, jv, jt, wf, wt), (pinch, fa, fv, grasp, peg, rel, last))| Observation {
            joint_position: jp,
            joint_velocity: jv,
            joint_torque: jt,
            wrist_force: wf,
            wrist_torque: wt,
            pinch_pose: pinch,
            finger_angle: fa,
            finger_velocity: fv,
            grasp,
            peg_pose: peg,
            peg_pose_in_pinch: rel,
            last_action: last,
        })
}

fn end_reason() -> impl Strategy<Value = EndReason> {
    prop_oneof![
        Just(EndReason::Steps),
        Just(EndReason::WrenchLimit),
        Just(EndReason::Watchdog),
        Just(EndReason::Stopped),
        any::<u8>().prop_map(|n| EndReason::Fault(FaultSource::StaleNode(n))),
        any::<u8>().prop_map(|n| EndReason::Fault(FaultSource::NodeEmergency(n))),
        Just(EndReason::Fault(FaultSource::Bus)),
        Just(EndReason::Fault(FaultSource::InvalidState)),
    ]
}

fn counters() -> impl Strategy<Value = EpisodeCounters> {
    prop::array::uniform6(any::<u32>()).prop_map(|c| EpisodeCounters {
        actions_missed: c[0],
        actions_rejected: c[1],
        actions_stale: c[2],
        qp_fallbacks: c[3],
        output_clamps: c[4],
        bus_stale_ticks: c[5],
    })
}

fn hello() -> impl Strategy<Value = Hello> {
    (any::<u16>(), any::<u64>()).prop_map(|(protocol_version, config_digest)| Hello { protocol_version, config_digest })
}

fn episode_start() -> impl Strategy<Value = EpisodeStart> {
    (tag(), any::<u32>(), orientation()).prop_map(|(tag, seed, orientation)| EpisodeStart { tag, seed, orientation })
}

fn learner_msg() -> impl Strategy<Value = LearnerMsg> {
    prop_oneof![
        hello().prop_map(LearnerMsg::Hello),
        episode_start().prop_map(LearnerMsg::StartEpisode),
        (tag(), action()).prop_map(|(tag, action)| LearnerMsg::Action(ActionMsg { tag, action })),
        tag().prop_map(LearnerMsg::Stop),
    ]
}

fn controller_msg() -> impl Strategy<Value = ControllerMsg> {
    prop_oneof![
        hello().prop_map(ControllerMsg::Hello),
        prop_oneof![
            any::<u16>().prop_map(|v| RejectReason::VersionMismatch { controller_version: v }),
            any::<u64>().prop_map(|d| RejectReason::DigestMismatch { controller_digest: d }),
            Just(RejectReason::NotNow),
            Just(RejectReason::ResetFailed),
        ]
        .prop_map(ControllerMsg::Rejected),
        episode_start().prop_map(ControllerMsg::EpisodeStarted),
        (tag(), observation())
            .prop_map(|(tag, observation)| ControllerMsg::Observation(ObservationMsg { tag, observation })),
        (tag(), end_reason(), counters()).prop_map(|(tag, reason, counters)| ControllerMsg::EpisodeEnd(EpisodeEnd {
            tag,
            reason,
            counters
        })),
    ]
}

/// Encoding, decoding and encoding again gives the same bytes (NaNs compare by bits this way).
fn assert_roundtrip<T: WireMessage + PartialEq + core::fmt::Debug>(msg: &T) -> Vec<u8> {
    let mut buf = [0u8; MAX_MESSAGE_LEN];
    let bytes = encode(msg, &mut buf).unwrap().to_vec();
    assert!(bytes.len() <= T::MAX_ENCODED_LEN);
    let back: T = decode(&bytes).unwrap();
    let mut buf2 = [0u8; MAX_MESSAGE_LEN];
    assert_eq!(encode(&back, &mut buf2).unwrap(), &bytes[..]);
    bytes
}

proptest! {
    #[test]
    fn learner_messages_roundtrip(msg in learner_msg()) {
        assert_roundtrip(&msg);
    }

    #[test]
    fn controller_messages_roundtrip(msg in controller_msg()) {
        assert_roundtrip(&msg);
    }

    #[test]
    fn inner_messages_roundtrip(h in hello(), s in episode_start(), t in tag(), a in action(), o in observation(),
                                r in end_reason(), c in counters()) {
        assert_roundtrip(&h);
        assert_roundtrip(&s);
        assert_roundtrip(&ActionMsg { tag: t, action: a });
        assert_roundtrip(&ObservationMsg { tag: t, observation: o });
        assert_roundtrip(&EpisodeEnd { tag: t, reason: r, counters: c });
    }

    #[test]
    fn truncated_and_oversized_inputs_are_errors(msg in controller_msg(), extra in any::<u8>()) {
        let bytes = assert_roundtrip(&msg);
        for n in 0..bytes.len() {
            prop_assert!(decode::<ControllerMsg>(&bytes[..n]).is_err(), "prefix of {} bytes decoded", n);
        }
        let mut longer = bytes.clone();
        longer.push(extra);
        prop_assert_eq!(decode::<ControllerMsg>(&longer), Err(Error::TrailingBytes));
    }

    #[test]
    fn random_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..400)) {
        if let Ok(msg) = decode::<ControllerMsg>(&bytes) {
            let mut buf = [0u8; MAX_MESSAGE_LEN];
            prop_assert_eq!(encode(&msg, &mut buf).unwrap(), &bytes[..]);
        }
        if let Ok(msg) = decode::<LearnerMsg>(&bytes) {
            let mut buf = [0u8; MAX_MESSAGE_LEN];
            prop_assert_eq!(encode(&msg, &mut buf).unwrap(), &bytes[..]);
        }
        let mut dec = FrameDecoder::<DECODER_LEN>::new();
        for &b in &bytes {
            if let Some(r) = dec.push(b) {
                prop_assert!(r.is_err(), "random bytes passed the CRC");
            }
        }
    }

    #[test]
    fn every_single_bit_flip_in_a_frame_is_caught(msg in learner_msg()) {
        let mut out = [0u8; MAX_FRAME_LEN];
        let frame = encode_framed(&msg, &mut out).unwrap().to_vec();
        for bit in 8..(frame.len() - 1) * 8 {
            let mut bad = frame.clone();
            bad[bit / 8] ^= 1 << (bit % 8);
            let mut dec = FrameDecoder::<DECODER_LEN>::new();
            for &b in &bad {
                if let Some(r) = dec.push(b) {
                    prop_assert!(r.is_err(), "flip of bit {} went undetected", bit);
                }
            }
        }
    }

    #[test]
    fn framing_survives_garbage_between_frames(
        msgs in prop::collection::vec(controller_msg(), 1..8),
        garbage in prop::collection::vec(prop::collection::vec(any::<u8>(), 0..64), 8),
    ) {
        let mut stream = Vec::new();
        for (msg, junk) in msgs.iter().zip(&garbage) {
            stream.extend_from_slice(junk);
            let mut out = [0u8; MAX_FRAME_LEN];
            stream.extend_from_slice(encode_framed(msg, &mut out).unwrap());
        }
        stream.extend_from_slice(&garbage[7]);
        let mut dec = FrameDecoder::<DECODER_LEN>::new();
        let mut got = Vec::new();
        for &b in &stream {
            if let Some(Ok(payload)) = dec.push(b) {
                got.push(decode::<ControllerMsg>(payload).unwrap());
            }
        }
        // NaN-safe comparison through the encodings.
        let enc = |m: &ControllerMsg| { let mut b = [0u8; MAX_MESSAGE_LEN]; encode(m, &mut b).unwrap().to_vec() };
        prop_assert_eq!(got.iter().map(enc).collect::<Vec<_>>(), msgs.iter().map(enc).collect::<Vec<_>>());
    }
}

fn encoded_len<T: WireMessage>(msg: &T) -> usize {
    let mut buf = [0u8; 1024];
    encode(msg, &mut buf).unwrap().len()
}

/// Worst-case values: varints at their maximum, the widest enum variants.
fn worst_tag() -> Tag {
    Tag { episode: u32::MAX, tick: u32::MAX }
}

fn worst_observation() -> ObservationMsg {
    let p = Pose { position: [f32::MAX; 3], orientation: [f32::MIN; 4] };
    ObservationMsg {
        tag: worst_tag(),
        observation: Observation {
            joint_position: [f32::MAX; 7],
            joint_velocity: [f32::MAX; 7],
            joint_torque: [f32::MAX; 7],
            wrist_force: [f32::MAX; 3],
            wrist_torque: [f32::MAX; 3],
            pinch_pose: p,
            finger_angle: f32::MAX,
            finger_velocity: f32::MAX,
            grasp: true,
            peg_pose: p,
            peg_pose_in_pinch: p,
            last_action: Action::from_array([f32::MAX; 5]),
        },
    }
}

fn worst_end() -> EpisodeEnd {
    let c = u32::MAX;
    EpisodeEnd {
        tag: worst_tag(),
        reason: EndReason::Fault(FaultSource::NodeEmergency(u8::MAX)),
        counters: EpisodeCounters {
            actions_missed: c,
            actions_rejected: c,
            actions_stale: c,
            qp_fallbacks: c,
            output_clamps: c,
            bus_stale_ticks: c,
        },
    }
}

#[test]
fn max_encoded_len_matches_worst_case_values() {
    let hello = Hello { protocol_version: u16::MAX, config_digest: u64::MAX };
    let start = EpisodeStart { tag: worst_tag(), seed: u32::MAX, orientation: OrientationRequest::Wrong };
    let action = ActionMsg { tag: worst_tag(), action: Action::from_array([f32::MIN; 5]) };
    assert_eq!(encoded_len(&hello), Hello::MAX_ENCODED_LEN);
    assert_eq!(encoded_len(&start), EpisodeStart::MAX_ENCODED_LEN);
    assert_eq!(encoded_len(&action), ActionMsg::MAX_ENCODED_LEN);
    assert_eq!(encoded_len(&worst_observation()), ObservationMsg::MAX_ENCODED_LEN);
    assert_eq!(encoded_len(&worst_end()), EpisodeEnd::MAX_ENCODED_LEN);

    let learner = [
        LearnerMsg::Hello(hello),
        LearnerMsg::StartEpisode(start),
        LearnerMsg::Action(action),
        LearnerMsg::Stop(worst_tag()),
    ];
    assert_eq!(learner.iter().map(encoded_len).max(), Some(LearnerMsg::MAX_ENCODED_LEN));
    let controller = [
        ControllerMsg::Hello(hello),
        ControllerMsg::Rejected(RejectReason::DigestMismatch { controller_digest: u64::MAX }),
        ControllerMsg::EpisodeStarted(start),
        ControllerMsg::Observation(worst_observation()),
        ControllerMsg::EpisodeEnd(worst_end()),
    ];
    assert_eq!(controller.iter().map(encoded_len).max(), Some(ControllerMsg::MAX_ENCODED_LEN));

    // The framed worst case fits the advertised frame buffer and decoder.
    let mut out = [0u8; MAX_FRAME_LEN];
    let frame = encode_framed(&controller[3], &mut out).unwrap();
    assert!(frame.len() <= MAX_FRAME_LEN);
    let mut dec = FrameDecoder::<DECODER_LEN>::new();
    let decoded: Vec<_> = frame.iter().filter_map(|&b| dec.push(b).map(|r| r.map(<[u8]>::to_vec))).collect();
    assert_eq!(decoded.len(), 1);
    assert!(decoded[0].is_ok());
}

#[test]
fn overlong_varints_are_refused() {
    // Found by the link_decode fuzz target: postcard reads [0xFA, 0x00] as the varint 122.
    assert_eq!(decode::<ControllerMsg>(&[0, 0xFA, 0x00, 0]), Err(Error::NonCanonical));
    assert!(decode::<ControllerMsg>(&[0, 122, 0]).is_ok());
}

#[test]
fn small_buffers_are_errors_not_panics() {
    let msg = ControllerMsg::Observation(worst_observation());
    let mut small = [0u8; 16];
    assert_eq!(encode(&msg, &mut small).map(<[u8]>::len), Err(Error::BufferTooSmall));
    assert_eq!(encode_framed(&msg, &mut small).map(<[u8]>::len), Err(Error::BufferTooSmall));
    let mut payload = [0u8; 8];
    assert_eq!(encode_frame(&[1; 40], &mut payload), Err(Error::BufferTooSmall));
}
