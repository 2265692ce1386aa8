//! Dropping a wrong-side peg: onto a 45° slope it often lands on another face (the paper's
//! reorientation by dropping); onto the flat floor it almost never does. Nothing tunnels.

mod common;

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sim_target::{Cell, CellCommand, ResetOptions, TipOrientation};

/// Drops a wrong-side peg with its lowest point `height` above the surface at `spot`, with a
/// random yaw and a few degrees of random tilt; returns the orientation it comes to rest in.
fn drop(cell: &mut Cell, seed: u64, spot: Vector3<f64>, height: f64) -> TipOrientation {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let yaw = rng.random_range(0.0..std::f64::consts::TAU);
    let tilt = |rng: &mut ChaCha8Rng| rng.random_range(-0.08..0.08);
    let rotation = UnitQuaternion::from_euler_angles(tilt(&mut rng), tilt(&mut rng), yaw)
        * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::FRAC_PI_2);
    let jitter = Vector3::new(rng.random_range(-0.01..0.01), rng.random_range(-0.01..0.01), 0.0);
    // Lowest point of the peg (handle corners reach ~0.062 m from the centre along the axis).
    let pose =
        Isometry3::from_parts(Translation3::from(spot + jitter + Vector3::new(0.0, 0.0, 0.0101 + height)), rotation);
    cell.reset(seed, &ResetOptions { peg_pose: Some(pose), ..ResetOptions::default() });
    assert_eq!(sim_target::truth::tip_orientation(&pose), TipOrientation::Wrong);
    cell.apply(&CellCommand::hold(40.0));
    for _ in 0..60 {
        cell.step_tick();
        assert!(
            cell.peg_pose().translation.vector.z > 0.0,
            "seed {seed}: the peg tunnelled to {:?}",
            cell.peg_pose().translation
        );
    }
    assert!(cell.peg_velocity().norm() < 0.01, "seed {seed}: the peg has not come to rest");
    cell.tip_orientation()
}

#[test]
fn a_slope_flips_the_peg_often_and_the_flat_floor_rarely() {
    let mut cell = common::cell();
    let layout = cell.config().layout.clone();
    let floor = Vector3::from(layout.basket_floor);
    // Mid-height of the +x slope: 45°, starting at the floor's edge.
    let rise = layout.slope_height / 2.0;
    let slope = floor + Vector3::new(layout.basket_half_size + rise, 0.0, rise);
    let n = 100;
    let on_slope = (0..n).filter(|&s| drop(&mut cell, 1000 + s, slope, 0.04) == TipOrientation::Right).count();
    let on_floor = (0..n).filter(|&s| drop(&mut cell, 2000 + s, floor, 0.04) == TipOrientation::Right).count();
    println!("flips: {on_slope}/{n} on the slope, {on_floor}/{n} on the flat floor");
    assert!((20..=60).contains(&on_slope), "{on_slope}/{n} flips on the slope");
    assert!(on_floor < 10, "{on_floor}/{n} flips on the flat floor");
}
