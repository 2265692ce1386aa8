//! The rewards against values worked out by hand from the paper's appendix equations.

use nalgebra::{UnitQuaternion, Vector3};
use offboard::rewards::{SuccessTracker, Task, TaskGeometry, rewards, shaped};
use protocol::link::{Observation, Pose};

fn geometry() -> TaskGeometry {
    TaskGeometry::of_cell(&sim_target::CellConfig::default())
}

fn pose(p: [f64; 3], r: UnitQuaternion<f64>) -> Pose {
    let q = r.quaternion();
    Pose { position: p.map(|x| x as f32), orientation: [q.w as f32, q.i as f32, q.j as f32, q.k as f32] }
}

/// A peg whose long axis points along `axis` with its centre at `centre`.
fn peg(centre: [f64; 3], axis: Vector3<f64>) -> Pose {
    let r = UnitQuaternion::rotation_between(&Vector3::x(), &axis)
        .unwrap_or_else(|| UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI));
    pose(centre, r)
}

fn obs(pinch: [f64; 3], peg_pose: Pose, finger: f32, grasp: bool) -> Observation {
    Observation {
        pinch_pose: pose(pinch, UnitQuaternion::identity()),
        peg_pose,
        finger_angle: finger,
        grasp,
        ..Observation::default()
    }
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() < 1e-5
}

#[test]
fn reach_open_grasp_lift() {
    let g = geometry();
    let p = [0.62, 0.0, 0.08];
    let lying = peg(p, Vector3::x());
    // Reach: inside tolerance, then 2 tolerances away along x: 1 − tanh²(2 · 0.2).
    let r = rewards(&obs([0.62 + 0.054, 0.0, 0.08], lying, 0.0, false), &g);
    assert!(close(r[Task::Reach.index()], 1.0));
    let r = rewards(&obs([0.62 + 0.11, 0.0, 0.08], lying, 0.0, false), &g);
    assert!(close(r[Task::Reach.index()], 1.0 - 0.4f64.tanh().powi(2)), "{}", r[0]);
    assert!(close(r[Task::Reach.index()], 0.855_639), "{}", r[0]);
    // Height counts against its 2 cm tolerance: (0.055, 0, 0.02) off is √2 tolerances.
    let r = rewards(&obs([0.62 + 0.055, 0.0, 0.10], lying, 0.0, false), &g);
    assert!(close(r[Task::Reach.index()], 1.0 - (2f64.sqrt() * 0.2).tanh().powi(2)));
    // Open: exactly open is 1; 0.2 rad closed gives 1 − tanh²(1).
    assert!(close(r[Task::Open.index()], 1.0));
    let r = rewards(&obs(p, lying, 0.2, false), &g);
    assert!(close(r[Task::Open.index()], 1.0 - 1f64.tanh().powi(2)), "{}", r[1]);
    assert!(close(r[Task::Open.index()], 0.419_974), "{}", r[1]);
    // Grasp: ½(closed + detected).
    let r = rewards(&obs(p, lying, 0.8, true), &g);
    assert!(close(r[Task::Grasp.index()], 1.0));
    let r = rewards(&obs(p, lying, 0.6, true), &g);
    assert!(close(r[Task::Grasp.index()], 0.5 * (0.419_974 + 1.0)), "{}", r[2]);
    let r = rewards(&obs(p, lying, 0.6, false), &g);
    assert!(close(r[Task::Grasp.index()], 0.5 * 0.419_974), "{}", r[2]);
    // Lift: linear from 0.08 to 0.18 m, clamped.
    for (z, expected) in [(0.07, 0.0), (0.08, 0.0), (0.13, 0.5), (0.18, 1.0), (0.25, 1.0)] {
        let r = rewards(&obs(p, peg([0.62, 0.0, z], Vector3::x()), 0.0, false), &g);
        assert!(close(r[Task::Lift.index()], expected), "z {z}: {}", r[3]);
    }
}

#[test]
fn push_align_insert_and_shaped() {
    let g = geometry();
    // A peg along +y whose tip is exactly at the hole target.
    let centre = |offset: Vector3<f64>| (g.hole_target.coords - Vector3::y() * g.tip_offset + offset).into();
    let at_target = peg(centre(Vector3::zeros()), Vector3::y());
    let r = rewards(&obs([0.62, 0.1, 0.2], at_target, 0.6, true), &g);
    assert!(close(r[Task::Push.index()], 1.0));
    assert!(close(r[Task::Align.index()], 1.0));
    assert!(close(r[Task::Insert.index()], 1.0));
    // 4 cm off across the hole: push 1 − tanh²(2 · 0.1); insert 0.
    let r = rewards(&obs([0.62, 0.1, 0.2], peg(centre(Vector3::new(0.04, 0.0, 0.0)), Vector3::y()), 0.6, true), &g);
    assert!(close(r[Task::Push.index()], 1.0 - 0.2f64.tanh().powi(2)), "{}", r[4]);
    assert!(close(r[Task::Insert.index()], 0.0));
    // 4.9 mm off: still inserted; 5.1 mm: not.
    let r = rewards(&obs([0.62, 0.1, 0.2], peg(centre(Vector3::new(0.0049, 0.0, 0.0)), Vector3::y()), 0.6, true), &g);
    assert!(close(r[Task::Insert.index()], 1.0));
    let r = rewards(&obs([0.62, 0.1, 0.2], peg(centre(Vector3::new(0.0051, 0.0, 0.0)), Vector3::y()), 0.6, true), &g);
    assert!(close(r[Task::Insert.index()], 0.0));
    // Align: 1 − α/π for the tip-first axis: across is ½, backwards 0.
    let across = rewards(&obs([0.6, 0.0, 0.2], peg([0.6, 0.0, 0.1], Vector3::x()), 0.0, false), &g);
    assert!(close(across[Task::Align.index()], 0.5), "{}", across[5]);
    let backwards = rewards(&obs([0.6, 0.0, 0.2], peg([0.6, 0.0, 0.1], -Vector3::y()), 0.0, false), &g);
    assert!(close(backwards[Task::Align.index()], 0.0), "{}", backwards[5]);
    // Insert needs 1 − α/π ≥ 0.8: a tip at the target but tilted by 0.21π is out, 0.19π in.
    for (tilt, inserted) in [(0.19, 1.0), (0.21, 0.0)] {
        let axis = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), tilt * std::f64::consts::PI) * Vector3::y();
        let c: [f64; 3] = (g.hole_target.coords - axis * g.tip_offset).into();
        let r = rewards(&obs([0.62, 0.1, 0.2], peg(c, axis), 0.6, true), &g);
        assert!(close(r[Task::Insert.index()], inserted), "tilt {tilt}π");
    }
    // Shaped: the mean.
    assert!(close(shaped(&r), r.iter().sum::<f64>() / 7.0));
}

#[test]
fn success_is_twenty_consecutive_inserted_ticks() {
    let mut s = SuccessTracker::default();
    for t in 0..19 {
        s.record(t, 1.0);
    }
    s.record(19, 0.0);
    assert!(!s.succeeded());
    assert_eq!(s.first_insert, Some(0));
    for t in 20..40 {
        s.record(t, 1.0);
    }
    assert_eq!(s.succeeded_at, Some(39));
}

/// The `i`th point of the van der Corput sequence in base `base`, in [0, 1): spread evenly,
/// with no random-number dependency.
fn radical_inverse(mut i: u64, base: u64) -> f64 {
    let (mut value, mut scale) = (0.0, 1.0 / base as f64);
    while i > 0 {
        value += (i % base) as f64 * scale;
        i /= base;
        scale /= base as f64;
    }
    value
}

#[test]
fn every_reward_and_the_shaped_one_lie_in_the_reward_range() {
    use offboard::rewards::REWARD_RANGE;
    let g = geometry();
    let [lowest, highest] = REWARD_RANGE;
    let within = |r: f64| (lowest..=highest).contains(&r);
    // Ten coordinates of a Halton sequence: the pinch and the peg anywhere in a 2 m box around
    // the cell, the peg's axis any way, the fingers past both ends of their travel.
    const BASES: [u64; 10] = [2, 3, 5, 7, 11, 13, 17, 19, 23, 29];
    for i in 1..20_000u64 {
        let u = BASES.map(|b| radical_inverse(i, b));
        let span = |x: f64| 2.0 * x - 1.0;
        let pinch = [span(u[0]), span(u[1]), span(u[2])];
        let centre = [span(u[3]), span(u[4]), span(u[5])];
        let axis = Vector3::new(span(u[6]), span(u[7]), span(u[8]));
        let finger = (2.0 * u[9] - 0.5) as f32;
        let o = obs(pinch, peg(centre, axis), finger, i % 2 == 0);
        let r = rewards(&o, &g);
        assert!(r.iter().all(|&x| within(x)) && within(shaped(&r)), "{r:?} at {o:?}");
    }
}
