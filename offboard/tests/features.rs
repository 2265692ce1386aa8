//! The observation features as the learner sees them: orientations that change continuously
//! when the peg turns (whatever sign the bus gives its quaternion), and every feature within the
//! range `offboard::features` states, over recorded scripted episodes.

use std::f64::consts::{FRAC_PI_2, PI};
use std::sync::{Arc, Mutex};

use nalgebra::{UnitQuaternion, Vector3};
use offboard::expert::{ExpertConfig, ExpertGeometry, ScriptedExpert};
use offboard::features::{FEATURES, FeatureFrame};
use offboard::policy::{EpisodeOutcome, EpisodeRequest, Policy};
use offboard::rewards::TaskGeometry;
use offboard::rig::{RigConfig, run_episodes};
use protocol::link::{Observation, OrientationRequest, Pose};

/// Where the peg's orientation sits among one tick's features.
const PEG_ORIENTATION: std::ops::Range<usize> = 42..48;

/// `r` as the bus carries it: the largest component made non-negative (`protocol::can`).
fn as_on_the_bus(r: UnitQuaternion<f64>) -> [f32; 4] {
    let q = [r.w, r.i, r.j, r.k];
    let largest = q.iter().copied().fold(0.0f64, |m, x| if x.abs() > m.abs() { x } else { m });
    q.map(|x| (if largest < 0.0 { -x } else { x }) as f32)
}

fn frame() -> FeatureFrame {
    let config = RigConfig::default();
    FeatureFrame::new(config.controller.action.clone(), &TaskGeometry::of_cell(&config.cell))
}

#[test]
fn the_pegs_orientation_features_are_continuous_through_a_full_yaw_turn_on_every_face() {
    let frame = frame();
    let step = 0.5f64.to_radians();
    let mut quaternion_jumped = false;
    // Lying on each of its four long faces, upright and upside down, each with and without a
    // sub-milliradian tilt.
    let faces = (0..4)
        .map(|k| UnitQuaternion::from_axis_angle(&Vector3::x_axis(), f64::from(k) * FRAC_PI_2))
        .chain([FRAC_PI_2, -FRAC_PI_2].map(|a| UnitQuaternion::from_axis_angle(&Vector3::y_axis(), a)));
    for face in faces {
        for tilt in [0.0, 3e-4] {
            let rest = face * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), tilt);
            let mut previous: Option<([f32; 6], [f32; 4])> = None;
            for i in 0..=(2.0 * PI / step).ceil() as usize {
                let yaw = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), i as f64 * step);
                let orientation = as_on_the_bus(yaw * rest);
                let obs = Observation {
                    peg_pose: Pose { position: [0.6, 0.0, 0.08], orientation },
                    ..Observation::default()
                };
                let f = frame.features(&obs);
                let matrix: [f32; 6] = f[PEG_ORIENTATION].try_into().unwrap();
                if let Some((m, q)) = previous {
                    let change = matrix.iter().zip(m).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
                    assert!(
                        change <= 1.01 * step as f32,
                        "face {face:?}, tilt {tilt}, yaw step {i}: jumped by {change}"
                    );
                    quaternion_jumped |= orientation.iter().zip(q).any(|(a, b)| (a - b).abs() > 0.5);
                }
                previous = Some((matrix, orientation));
            }
        }
    }
    // The test turns the peg far enough that the bus's quaternion itself does jump.
    assert!(quaternion_jumped, "no quaternion sign flip was exercised");
}

/// Scripted episodes, recorded, for both orientations of the peg.
fn scripted(seeds: &[u32]) -> Vec<EpisodeOutcome> {
    let config = RigConfig::default();
    let geometry = ExpertGeometry::of_cell(&config.cell);
    let factory: offboard::rig::PolicyFactory =
        Box::new(move || Box::new(ScriptedExpert::new(geometry, ExpertConfig::default())) as Box<dyn Policy + Send>);
    let requests = [OrientationRequest::Right, OrientationRequest::Wrong]
        .into_iter()
        .flat_map(|orientation| seeds.iter().map(move |&seed| (orientation, seed)))
        .enumerate()
        .map(|(i, (orientation, seed))| EpisodeRequest {
            episode: i as u32 + 1,
            seed,
            orientation,
            stop_on_success: true,
            record: true,
        })
        .collect();
    let outcomes = Arc::new(Mutex::new(Vec::new()));
    let sink = outcomes.clone();
    run_episodes(&config, factory, requests, move |o| sink.lock().unwrap().push(o.clone()), |_, _| {}).unwrap();
    Arc::try_unwrap(outcomes).unwrap().into_inner().unwrap()
}

/// The Sawyer's joint limits, |q| ≤, rad (URDF).
const JOINT_LIMITS: [f32; 7] = [3.0503, 3.8095, 3.0426, 3.0439, 2.9761, 2.9761, 4.7124];

/// The range each feature keeps to, as `offboard::features` states it.
fn stated_range(i: usize) -> (f32, f32) {
    match i {
        0..7 => (-JOINT_LIMITS[i], JOINT_LIMITS[i]), // joint positions, rad
        7..14 => (-3.5, 3.5),                        // joint velocities, rad/s
        14..21 => (-1.0, 1.0),                       // joint torques ÷ effort limits
        21..27 => (-4.0, 4.0),                       // wrist force ÷ 50 N, torque ÷ 5 N·m
        27..30 => (-5.0, 5.0),                       // pinch position − hole ÷ 10 cm
        30..36 => (-1.0, 1.0),                       // pinch orientation
        36..38 => (-4.0, 4.0),                       // finger angle, rad, and velocity, rad/s
        38 => (0.0, 1.0),                            // grasp
        39..42 => (-5.0, 5.0),                       // peg position − hole ÷ 10 cm
        42..48 => (-1.0, 1.0),                       // peg orientation
        48..51 => (-5.0, 5.0),                       // peg in the pinch frame ÷ 10 cm
        51..57 => (-1.0, 1.0),                       // its orientation
        _ => (-1.0, 1.0),                            // the last action, in the box
    }
}

#[test]
fn every_feature_stays_within_its_stated_range_over_scripted_episodes() {
    let frame = frame();
    let mut seen = [(f32::INFINITY, f32::NEG_INFINITY); FEATURES];
    for outcome in scripted(&[1, 2]) {
        assert!(outcome.success.succeeded(), "seed {}: {:?}", outcome.request.seed, outcome.end);
        for step in &outcome.steps {
            for (i, &x) in frame.features(&step.observation.observation).iter().enumerate() {
                let (lo, hi) = stated_range(i);
                assert!(
                    x.is_finite() && (lo..=hi).contains(&x),
                    "feature {i} = {x} at tick {}",
                    step.observation.tag.tick
                );
                seen[i] = (seen[i].0.min(x), seen[i].1.max(x));
            }
        }
    }
    // The positions relative to the hole are of unit size, as scaled: the peg travels from the
    // basket (tens of centimetres away) to the hole.
    let travel = |i: usize| seen[i].1 - seen[i].0;
    assert!((39..42).any(|i| travel(i) > 1.0), "{:?}", &seen[39..42]);
}

#[test]
fn a_checkpoint_for_another_feature_layout_is_refused_and_names_its_file() {
    use learner::nets::{CriticNetConfig, PolicyNetConfig};
    use learner::{Agent, Dims, LearnerConfig};
    let config = LearnerConfig {
        policy: PolicyNetConfig {
            torso: vec![8],
            component_hidden: vec![4],
            categorical_hidden: vec![4],
            ..Default::default()
        },
        critic: CriticNetConfig { torso: vec![8], head_hidden: vec![4] },
        ..LearnerConfig::sacx(7)
    };
    // The 56-feature layout of earlier builds: 3 ticks of 56.
    let old = Agent::<learner::backend::Train>::new(config, Dims { observation: 168, action: 5 }, 1).unwrap();
    let dir = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("features");
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("agent.ckpt");
    offboard::checkpoint::save(&old, &path).unwrap();
    let message = offboard::checkpoint::load(&path).err().expect("an agent of another layout loaded").to_string();
    assert!(message.contains(&path.display().to_string()) && message.contains("168"), "{message}");
    assert!(message.contains("another feature layout"), "{message}");
    std::fs::remove_dir_all(&dir).unwrap();
}
