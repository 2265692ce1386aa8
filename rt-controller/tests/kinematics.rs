//! The robot description against the facts file, forward kinematics against an independent
//! derivation, and the Jacobian against finite differences.

use nalgebra::{UnitQuaternion, Vector3};
use rt_controller::config::START_POSTURE;
use rt_controller::robot::{JOINTS, Joints, RobotModel};

const FACTS: &str = include_str!("../../robot/facts/sawyer_2f85.toml");

fn facts() -> toml::Table {
    FACTS.parse().unwrap()
}

fn f64s(v: &toml::Value) -> Vec<f64> {
    v.as_array().unwrap().iter().map(|x| x.as_float().or_else(|| x.as_integer().map(|i| i as f64)).unwrap()).collect()
}

fn get<'a>(t: &'a toml::Table, path: &str) -> &'a toml::Value {
    let mut v = t.get(path.split('.').next().unwrap()).unwrap();
    for key in path.split('.').skip(1) {
        v = v.get(key).unwrap_or_else(|| panic!("facts has no {path}"));
    }
    v
}

#[test]
fn urdf_matches_the_facts() {
    let model = RobotModel::sawyer_2f85().unwrap();
    let facts = facts();
    for (i, joint) in model.joints.iter().enumerate() {
        let name = format!("right_j{i}");
        assert_eq!(joint.name, name);
        let f = get(&facts, &format!("sawyer.joints.{name}"));
        let xyz = f64s(&f["origin_xyz"]);
        let rpy = f64s(&f["origin_rpy"]);
        let t = joint.origin.translation.vector;
        assert!((t - Vector3::new(xyz[0], xyz[1], xyz[2])).norm() < 1e-12, "{name} origin");
        let r = UnitQuaternion::from_euler_angles(rpy[0], rpy[1], rpy[2]);
        assert!(joint.origin.rotation.angle_to(&r) < 1e-9, "{name} rpy");
        assert_eq!(f64s(&f["axis"]), vec![0.0, 0.0, 1.0]);
        assert_eq!(joint.axis.into_inner(), Vector3::z());
        assert_eq!(joint.lower, f["lower"].as_float().unwrap(), "{name} lower");
        assert_eq!(joint.upper, f["upper"].as_float().unwrap(), "{name} upper");
        assert_eq!(joint.velocity, f["velocity"].as_float().unwrap(), "{name} velocity");
        assert_eq!(joint.effort, f["effort"].as_float().unwrap(), "{name} effort");
    }
    // Tool chain: flange 0.0245 (+90° yaw), FT300 0.0415, gripper to pinch 0.1558 (= 0.007 + 0.0038 + 0.145).
    let flange = get(&facts, "stack_summary.right_l6_to_right_hand_z").as_float().unwrap();
    let ft = get(&facts, "stack_summary.ft300_z").as_float().unwrap();
    let gripper = get(&facts, "stack_summary.gripper_mount_to_pinch_z").as_float().unwrap();
    let frames = get(&facts, "gripper_2f85.menagerie_frames");
    let parts = f64s(&frames["base_mount_pos"])[2] + f64s(&frames["base_pos"])[2] + f64s(&frames["pinch_site_pos"])[2];
    assert!((parts - gripper).abs() < 1e-12);
    let tool = model.tool;
    assert!((tool.translation.vector - Vector3::new(0.0, 0.0, flange + ft + gripper)).norm() < 1e-9);
    let yaw = f64s(get(&facts, "sawyer.right_hand.origin_rpy"))[2];
    assert!(tool.rotation.angle_to(&UnitQuaternion::from_euler_angles(0.0, 0.0, yaw)) < 1e-9);
    assert!((model.sensor.translation.vector - Vector3::new(0.0, 0.0, flange + ft)).norm() < 1e-9);
}

/// Forward kinematics written out with plain 4×4 arrays straight from the facts file: an
/// implementation that shares nothing with the crate's.
fn reference_fk(q: &[f64; JOINTS]) -> [[f64; 4]; 4] {
    type M = [[f64; 4]; 4];
    fn mul(a: &M, b: &M) -> M {
        let mut c = [[0.0; 4]; 4];
        for i in 0..4 {
            for j in 0..4 {
                c[i][j] = (0..4).map(|k| a[i][k] * b[k][j]).sum();
            }
        }
        c
    }
    fn transform(xyz: [f64; 3], rpy: [f64; 3]) -> M {
        let (sr, cr) = rpy[0].sin_cos();
        let (sp, cp) = rpy[1].sin_cos();
        let (sy, cy) = rpy[2].sin_cos();
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr, xyz[0]],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr, xyz[1]],
            [-sp, cp * sr, cp * cr, xyz[2]],
            [0.0, 0.0, 0.0, 1.0],
        ]
    }
    let facts = facts();
    let mut m = transform([0.0; 3], [0.0; 3]);
    for (i, qi) in q.iter().enumerate() {
        let f = get(&facts, &format!("sawyer.joints.right_j{i}"));
        let xyz = f64s(&f["origin_xyz"]);
        let rpy = f64s(&f["origin_rpy"]);
        m = mul(&m, &transform([xyz[0], xyz[1], xyz[2]], [rpy[0], rpy[1], rpy[2]]));
        m = mul(&m, &transform([0.0; 3], [0.0, 0.0, *qi]));
    }
    let tool_z = get(&facts, "stack_summary.right_l6_to_right_hand_z").as_float().unwrap()
        + get(&facts, "stack_summary.right_hand_to_pinch_z").as_float().unwrap();
    let yaw = f64s(get(&facts, "sawyer.right_hand.origin_rpy"))[2];
    mul(&m, &transform([0.0, 0.0, tool_z], [0.0, 0.0, yaw]))
}

fn pose_of(name: &str) -> [f64; JOINTS] {
    f64s(get(&facts(), &format!("sawyer.poses.{name}"))).try_into().unwrap()
}

#[test]
fn forward_kinematics_matches_independent_derivations() {
    let model = RobotModel::sawyer_2f85().unwrap();
    // Pinch positions of the named poses, computed separately with numpy from the facts.
    let numpy = [
        (pose_of("neutral"), [0.4497534439, 0.1603, 0.018454115], [0.0007889803, 0.0, -0.9999996888]),
        ([0.0; JOINTS], [1.2128, 0.1603, 0.3169983706], [1.0, 0.0, -0.0000073464]),
        (pose_of("shipping"), [0.2190426798, 0.1603, 0.6731600241], [0.0008036731, 0.0, 0.9999996771]),
    ];
    for (q, p, approach) in numpy {
        let kin = model.kinematics(&Joints::from(q));
        let t = kin.pinch.translation.vector;
        assert!((t - Vector3::from(p)).norm() < 1e-8, "{q:?}: {t}");
        assert!((kin.pinch.rotation * Vector3::z() - Vector3::from(approach)).norm() < 1e-8);
    }
    // Random joint vectors against the plain-array implementation.
    let mut state = 0x1234_5678_u64;
    for _ in 0..200 {
        let q: [f64; JOINTS] = std::array::from_fn(|_| {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((state >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 6.0
        });
        let m = reference_fk(&q);
        let kin = model.kinematics(&Joints::from(q));
        let r = kin.pinch.rotation.to_rotation_matrix();
        for i in 0..3 {
            assert!((kin.pinch.translation.vector[i] - m[i][3]).abs() < 1e-12);
            for j in 0..3 {
                assert!((r[(i, j)] - m[i][j]).abs() < 1e-12);
            }
        }
    }
}

#[test]
fn start_posture_points_down_above_the_basket() {
    let model = RobotModel::sawyer_2f85().unwrap();
    let kin = model.kinematics(&Joints::from(START_POSTURE));
    assert!((kin.pinch.translation.vector - Vector3::new(0.62, 0.0, 0.22)).norm() < 1e-4);
    let approach = kin.pinch.rotation * Vector3::z();
    assert!(approach.angle(&-Vector3::z()) < 1e-3);
}

#[test]
fn jacobian_matches_finite_differences() {
    let model = RobotModel::sawyer_2f85().unwrap();
    let h = 1e-6;
    for q0 in [pose_of("neutral"), START_POSTURE, [0.3, -0.5, 1.0, 1.2, -0.7, 0.4, 2.0]] {
        let q = Joints::from(q0);
        let kin = model.kinematics(&q);
        for j in 0..JOINTS {
            let mut plus = q;
            let mut minus = q;
            plus[j] += h;
            minus[j] -= h;
            let (a, b) = (model.kinematics(&plus).pinch, model.kinematics(&minus).pinch);
            let dp = (a.translation.vector - b.translation.vector) / (2.0 * h);
            let dr = (a.rotation * b.rotation.inverse()).scaled_axis() / (2.0 * h);
            for i in 0..3 {
                assert!((kin.jacobian[(i, j)] - dp[i]).abs() < 1e-6, "linear ({i},{j})");
                assert!((kin.jacobian[(3 + i, j)] - dr[i]).abs() < 1e-6, "angular ({i},{j})");
            }
        }
    }
}

#[test]
fn broken_descriptions_are_errors() {
    let six = rt_controller::robot::SAWYER_2F85_URDF
        .replace(r#"<joint name="right_j3" type="revolute">"#, r#"<joint name="right_j3" type="fixed">"#);
    assert!(RobotModel::from_urdf(&six, "right_arm_base_link", "ft300_sensor", "pinch").is_err());
    assert!(RobotModel::from_urdf("<robot", "a", "b", "c").is_err());
    assert!(
        RobotModel::from_urdf(rt_controller::robot::SAWYER_2F85_URDF, "right_arm_base_link", "ft300_sensor", "nowhere")
            .is_err()
    );
}
