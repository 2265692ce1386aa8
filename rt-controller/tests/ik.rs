//! The QP differential IK: equal to damped least squares when unconstrained, never violating a
//! bound, bounded at singularities; and the whole controller in a closed kinematic loop.

mod common;

use nalgebra::{Vector3, Vector6};
use rt_controller::config::{IkConfig, START_POSTURE};
use rt_controller::ik::{IkLimits, IkRequest, IkStatus, QpIk};
use rt_controller::robot::{JOINTS, Joints, RobotModel};
use rt_controller::{ControllerConfig, TickOutput};

struct Rng(u64);

impl Rng {
    fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        lo + (hi - lo) * ((self.0 >> 11) as f64 / (1u64 << 53) as f64)
    }
}

fn setup() -> (RobotModel, IkConfig, QpIk) {
    let model = RobotModel::sawyer_2f85().unwrap();
    let config = ControllerConfig::default();
    let limits = IkLimits {
        q_min: model.lower_limits(),
        q_max: model.upper_limits(),
        qdot_max: model.velocity_limits() * config.ik.velocity_scale,
        dt: config.tick_period,
    };
    let ik = QpIk::new(&config.ik, limits).unwrap();
    (model, config.ik, ik)
}

fn near_start(rng: &mut Rng, spread: f64) -> Joints {
    Joints::from_fn(|i, _| START_POSTURE[i] + rng.uniform(-spread, spread))
}

#[test]
fn qp_equals_damped_least_squares_when_no_bound_is_active() {
    let (model, config, mut ik) = setup();
    let mut rng = Rng(7);
    let mut compared = 0;
    for _ in 0..500 {
        let q = near_start(&mut rng, 0.3);
        let kin = model.kinematics(&q);
        let twist = Vector6::from_fn(|_, _| rng.uniform(-0.01, 0.01));
        let req = IkRequest { kinematics: &kin, q: &q, twist };
        let dls = ik.damped_least_squares(&req);
        // Only where the unconstrained optimum is strictly inside every bound.
        let b = ik.bounds(&q);
        let p = kin.pinch.translation.vector + kin.jacobian.fixed_rows::<3>(0) * dls * 0.05 / config.limit_approach;
        let ws = &config.workspace;
        let inside = (0..JOINTS).all(|i| dls[i] < b.upper[i] - 1e-3 && dls[i] > b.lower[i] + 1e-3)
            && (0..3).all(|a| p[a] < ws.max[a] - 1e-3 && p[a] > ws.min[a] + 1e-3);
        if !inside {
            continue;
        }
        let qp = ik.solve(&req);
        assert!(matches!(qp.status, IkStatus::Qp { .. }), "{:?}", qp.status);
        let diff = (qp.qdot - dls).amax();
        assert!(diff <= 1e-6, "QP and DLS differ by {diff:e}");
        compared += 1;
    }
    assert!(compared > 300, "only {compared} unconstrained samples");
}

#[test]
fn qp_never_violates_a_bound_over_10000_random_ticks() {
    let (model, config, mut ik) = setup();
    let mut rng = Rng(11);
    let (lo, hi) = (model.lower_limits(), model.upper_limits());
    let mut fallbacks = 0;
    let mut workspace_checked = 0;
    for n in 0..10_000 {
        // Half near the start posture, half anywhere in (and slightly beyond) the joint range.
        let q = if n % 2 == 0 {
            near_start(&mut rng, 0.5)
        } else {
            Joints::from_fn(|i, _| rng.uniform(lo[i] - 0.02, hi[i] + 0.02))
        };
        let kin = model.kinematics(&q);
        let scale = [0.05, 0.5, 5.0][n % 3];
        let twist = Vector6::from_fn(|_, _| rng.uniform(-scale, scale));
        let sol = ik.solve(&IkRequest { kinematics: &kin, q: &q, twist });
        let b = ik.bounds(&q);
        for i in 0..JOINTS {
            assert!(sol.qdot[i] <= b.upper[i] + 1e-6 && sol.qdot[i] >= b.lower[i] - 1e-6, "tick {n} joint {i}");
        }
        match sol.status {
            IkStatus::Fallback(_) => fallbacks += 1,
            IkStatus::Qp { .. } => {
                // The workspace rows hold for every solved QP.
                let k = config.limit_approach / 0.05;
                let p = kin.pinch.translation.vector;
                let v = kin.jacobian.fixed_rows::<3>(0) * sol.qdot;
                for a in 0..3 {
                    assert!(v[a] <= k * (config.workspace.max[a] - p[a]) + 1e-6, "tick {n} axis {a}");
                    assert!(-v[a] <= k * (p[a] - config.workspace.min[a]) + 1e-6, "tick {n} axis {a}");
                }
                workspace_checked += 1;
            }
        }
    }
    assert!(workspace_checked > 5000, "{workspace_checked} solved, {fallbacks} fallbacks");
}

#[test]
fn bounded_at_and_near_singular_configurations() {
    let (model, _, mut ik) = setup();
    let vmax = model.velocity_limits();
    // Stretched arm (all zero), wrist singularity (j5 = 0), elbow straight (j3 = 0).
    let singular =
        [[0.0; JOINTS], [-0.3, -1.28, 0.06, 1.44, -0.02, 0.0, 3.08], [-0.3, -1.28, 0.06, 0.0, -0.02, 1.4, 3.08]];
    let mut rng = Rng(3);
    for base in singular {
        for eps in [0.0, 1e-8, 1e-5, 1e-3, 1e-2] {
            let q = Joints::from_fn(|i, _| base[i] + rng.uniform(-eps, eps));
            let kin = model.kinematics(&q);
            for _ in 0..20 {
                let twist = Vector6::from_fn(|_, _| rng.uniform(-0.05, 0.05));
                let sol = ik.solve(&IkRequest { kinematics: &kin, q: &q, twist });
                for i in 0..JOINTS {
                    assert!(sol.qdot[i].is_finite());
                    assert!(sol.qdot[i].abs() <= vmax[i] + 1e-6, "{base:?} {eps}: {}", sol.qdot);
                }
            }
        }
    }
}

/// Runs the controller in a closed loop with an ideal arm for `ticks` ticks of one constant action.
fn closed_loop(action: [f32; 5], ticks: u32) -> (Vec<Joints>, Vec<TickOutput>) {
    let config = ControllerConfig { episode_ticks: ticks + 1, ..ControllerConfig::default() };
    let dt = config.tick_period;
    let mut c = common::controller(config);
    c.start_episode(1);
    let mut q = Joints::from(START_POSTURE);
    let (mut qs, mut outs) = (vec![q], vec![]);
    for tick in 0..ticks {
        let out = common::tick_with(&mut c, common::snapshot(tick, &q, [0.0; 3], [0.0; 3]), Some(action));
        assert!(out.end.is_none(), "{:?}", out.end);
        common::integrate(&mut q, &out, dt);
        qs.push(q);
        outs.push(out);
    }
    (qs, outs)
}

#[test]
fn closed_loop_tracks_velocity_and_keeps_pointing_down() {
    let model = RobotModel::sawyer_2f85().unwrap();
    for v in [[0.02f32, 0.0, 0.0], [0.0, -0.02, 0.0], [0.0, 0.0, 0.01], [0.01, 0.01, -0.01]] {
        let ticks = 200; // 10 s
        let (qs, outs) = closed_loop([v[0], v[1], v[2], 0.0, 0.0], ticks);
        assert!(outs.iter().all(|o| o.hold.is_none()));
        let p0 = model.kinematics(&qs[0]).pinch.translation.vector;
        let vel = Vector3::new(f64::from(v[0]), f64::from(v[1]), f64::from(v[2]));
        let mut worst_position: f64 = 0.0;
        let mut worst_tilt: f64 = 0.0;
        for (k, q) in qs.iter().enumerate() {
            let pinch = model.kinematics(q).pinch;
            let expected = p0 + vel * (k as f64 * 0.05);
            worst_position = worst_position.max((pinch.translation.vector - expected).norm());
            worst_tilt = worst_tilt.max((pinch.rotation * Vector3::z()).angle(&-Vector3::z()));
        }
        assert!(worst_position <= 1e-3, "{v:?}: position error {worst_position} m");
        assert!(worst_tilt <= 1f64.to_radians(), "{v:?}: tilt {} deg", worst_tilt.to_degrees());
    }
}

#[test]
fn at_a_joint_limit_the_arm_slows_and_stops() {
    // A constant (negative) yaw rate turns the last joint into its upper limit (4.7124 rad) after ~3.3 s.
    let model = RobotModel::sawyer_2f85().unwrap();
    let upper = model.upper_limits()[6];
    let (qs, _) = closed_loop([0.0, 0.0, 0.0, -0.5, 0.0], 300);
    let j6: Vec<f64> = qs.iter().map(|q| q[6]).collect();
    assert!(j6.iter().all(|&x| x < upper), "passed the limit: {}", j6.iter().cloned().fold(f64::MIN, f64::max));
    let last = *j6.last().unwrap();
    let margin = IkConfig::default().joint_margin;
    assert!(last > upper - margin - 1e-3, "stopped early at {last}");
    // Slows down, then stops: the steps shrink monotonically into the stop and stay stopped.
    let steps: Vec<f64> = j6.windows(2).map(|w| w[1] - w[0]).collect();
    let at_speed = steps.iter().cloned().fold(0.0, f64::max);
    let stop = steps.iter().position(|s| s.abs() < 1e-4 * at_speed).expect("the joint stops");
    assert!(steps[stop..].iter().all(|s| s.abs() < 1e-4 * at_speed), "moves again after stopping");
    let approach = &steps[stop - 8..stop];
    assert!(approach.windows(2).all(|w| w[1] < w[0]), "not slowing into the limit: {approach:?}");
}
