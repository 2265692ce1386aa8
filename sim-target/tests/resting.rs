//! Resets, a resting peg and the zeroed wrist sensor.

mod common;

use nalgebra::Vector3;
use protocol::link::OrientationRequest;
use sim_target::{CellCommand, ResetOptions, TipOrientation};

#[test]
fn reset_statistics_balance_both_orientations() {
    let mut cell = common::cell();
    let mut right = 0;
    for seed in 0..200 {
        cell.reset(seed, &ResetOptions::default());
        let peg = cell.peg_pose();
        let floor = Vector3::from(cell.config().layout.basket_floor);
        assert!(
            (peg.translation.vector.z - floor.z - 0.010).abs() < 5e-4,
            "seed {seed}: peg at {}",
            peg.translation.vector
        );
        if cell.tip_orientation() == TipOrientation::Right {
            right += 1;
        }
    }
    assert!((80..=120).contains(&right), "{right} of 200 right");
    for (request, expected) in
        [(OrientationRequest::Right, TipOrientation::Right), (OrientationRequest::Wrong, TipOrientation::Wrong)]
    {
        for seed in 0..20 {
            cell.reset(seed, &ResetOptions { orientation: request, ..ResetOptions::default() });
            assert_eq!(cell.tip_orientation(), expected, "seed {seed}");
        }
    }
}

#[test]
fn resting_peg_stays_put_and_the_sensor_reads_zero() {
    let mut cell = common::cell();
    cell.reset(7, &ResetOptions::default());
    let start = cell.peg_pose();
    cell.apply(&CellCommand::hold(40.0));
    let mut worst_force: f64 = 0.0;
    for _ in 0..200 {
        cell.step_tick();
        let s = cell.state();
        worst_force = worst_force.max(s.wrench.force.iter().map(|f| f.abs()).fold(0.0, f64::max));
    }
    let drift = (cell.peg_pose().translation.vector - start.translation.vector).norm();
    assert!(drift <= 1e-4, "drift {drift} m");
    assert!(worst_force < 0.05, "sensor reads {worst_force} N in free air");
}

/// The fingers' drive pushes between the palm and the fingers, so moving them in free air loads
/// the wrist only by their inertia. (A drive that overshot every physics step made the pair slosh
/// and the wrist read 10 N while closing.)
#[test]
fn closing_and_opening_in_free_air_barely_loads_the_wrist() {
    let mut cell = common::cell();
    let mut worst_force: f64 = 0.0;
    for finger_velocity in [1.0, -1.0] {
        for _ in 0..30 {
            common::fingers_only(&mut cell, finger_velocity, 1);
            let s = cell.state();
            worst_force = worst_force.max(s.wrench.force.iter().map(|f| f.abs()).fold(0.0, f64::max));
        }
    }
    assert!(worst_force < 1.0, "closing and opening in free air, the sensor read {worst_force} N");
    println!("closing and opening in free air: at most {worst_force:.2} N");
}

#[test]
fn sensor_noise_has_the_datasheet_spread() {
    let mut config = sim_target::CellConfig::default();
    config.sensor.noise = true;
    let mut cell = sim_target::Cell::new(config).unwrap();
    cell.apply(&CellCommand::hold(40.0));
    cell.step_tick();
    let samples: Vec<_> = (0..4000).map(|_| cell.state().wrench).collect();
    let std = |f: &dyn Fn(&sim_target::Wrench) -> f64| {
        let mean = samples.iter().map(f).sum::<f64>() / samples.len() as f64;
        (samples.iter().map(|w| (f(w) - mean).powi(2)).sum::<f64>() / samples.len() as f64).sqrt()
    };
    for (i, expected) in [1.2, 1.2, 0.5].into_iter().enumerate() {
        let s = std(&|w| w.force[i]);
        assert!((s - expected).abs() < 0.1 * expected, "force axis {i}: σ = {s}");
    }
    for (i, expected) in [0.02, 0.02, 0.12].into_iter().enumerate() {
        let s = std(&|w| w.torque[i]);
        assert!((s - expected).abs() < 0.1 * expected, "torque axis {i}: σ = {s}");
    }
}
