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

/// While the arm speeds up in free air the wrist carries the tool's whole inertia: over the
/// speed-up the readings add up to the tool's change of momentum (the force on the sensor is
/// m (g − a); zeroed, its integral is −m Δv).
#[test]
fn speeding_up_in_free_air_the_wrist_reads_the_tools_momentum() {
    /// The 2F-85's mass (datasheet), kg.
    const TOOL_MASS: f64 = 0.925;
    let mut cell = common::cell();
    cell.reset(7, &ResetOptions::default());
    let c = common::command(&cell, Vector3::new(0.03, 0.04, 0.0), 0.0, 0.0);
    cell.apply(&c);
    // 50 ms in 1 ms steps, a reading at the end of each 10 ms sensor window; the drives reach
    // their velocity within the first window.
    let mut impulse = Vector3::zeros();
    let mut last_pinch = cell.pinch_pose().translation.vector;
    let mut velocity = Vector3::zeros();
    for step in 1..=50 {
        cell.physics_step();
        if step % 10 == 0 {
            impulse += cell.sensor_pose().rotation * Vector3::from(cell.wrench().force) * 0.01;
            let pinch = cell.pinch_pose().translation.vector;
            velocity = (pinch - last_pinch) / 0.01;
            last_pinch = pinch;
        }
    }
    let expected = -TOOL_MASS * velocity;
    println!("impulse {impulse:?} N·s, expected {expected:?} N·s (tool at {velocity:?} m/s)");
    assert!(
        (impulse - expected).norm() < 0.05 * expected.norm(),
        "the readings add up to {impulse:?} N·s, the tool's momentum changed by {:?}",
        -expected
    );
}

/// In free air the fingers turn with the palm as one rigid tool, the wrist turning fast.
#[test]
fn the_fingers_turn_with_the_palm() {
    let mut cell = common::cell();
    cell.reset(7, &ResetOptions::default());
    let twist = common::turn_wrist(&mut cell, 40);
    assert!(twist < 1e-4, "a finger turned {twist:.2e} rad against the palm");
}
