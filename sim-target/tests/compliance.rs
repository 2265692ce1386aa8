//! The compliant arm (`[arm.compliance]`): it yields to a touch, so the wrist force rises over
//! several ticks where the rigid arm's jumps past the controller's 15 N in one; in free air it
//! follows its commands as the rigid arm does.

mod common;

use nalgebra::Vector3;
use sim_target::config::JointCompliance;
use sim_target::{Cell, CellConfig, ResetOptions};

fn cell(compliant: bool) -> Cell {
    let mut config = CellConfig::default();
    config.arm.compliance = compliant.then(JointCompliance::default);
    Cell::new(config).unwrap()
}

/// The largest force component at the wrist, N.
fn largest_force(cell: &Cell) -> f64 {
    cell.wrench().force.iter().fold(0.0, |m, f| m.max(f.abs()))
}

/// Closes the fingers over a peg lying at the basket's centre, then lowers the pinch point at
/// `speed` (m/s) onto it. Returns the largest wrist force of every tick from the first one that
/// reads over 0.5 N until one reads over 15 N (or 40 ticks).
fn press(cell: &mut Cell, speed: f64) -> Vec<f64> {
    let floor = cell.config().layout.basket_floor;
    let peg = common::peg_along_y(floor);
    cell.reset(1, &ResetOptions { peg_pose: Some(peg), ..ResetOptions::default() });
    let above = peg.translation.vector + Vector3::new(0.0, 0.0, 0.04);
    common::move_to(cell, above, Some(std::f64::consts::FRAC_PI_2), 0.05, 1.0, 200);
    common::fingers_only(cell, 1.0, 20);
    let mut forces = Vec::new();
    for _ in 0..200 {
        let c = common::command(cell, Vector3::new(0.0, 0.0, -speed), 0.0, 0.0);
        cell.apply(&c);
        cell.step_tick();
        let f = largest_force(cell);
        if f > 0.5 || !forces.is_empty() {
            forces.push(f);
        }
        if f > 15.0 || forces.len() >= 40 {
            break;
        }
    }
    assert!(!forces.is_empty(), "the fingers never touched the peg at {speed} m/s");
    forces
}

#[test]
fn a_press_builds_up_over_ticks_on_the_compliant_arm_and_jumps_past_the_limit_on_the_rigid_one() {
    // Readings at or under 15 N before the first one over it: the ticks a policy has to stop.
    let warnings = |forces: &[f64]| forces.iter().take_while(|&&f| f <= 15.0).count();
    for (speed, least_warnings) in [(0.005, 10), (0.015, 3), (0.05, 0)] {
        let rigid = press(&mut cell(false), speed);
        let compliant = press(&mut cell(true), speed);
        println!("{:.0} mm/s: rigid {rigid:.2?}\n  compliant {compliant:.2?}", speed * 1e3);
        assert_eq!(warnings(&rigid), 0, "rigid arm at {speed} m/s: {rigid:.2?}");
        assert!(warnings(&compliant) >= least_warnings, "compliant arm at {speed} m/s: {compliant:.2?}");
        // Its first reading is a fraction of the rigid arm's (at the top speed, still over the
        // limit).
        assert!(
            compliant[0] < 0.25 * rigid[0],
            "first readings: rigid {:.1} N, compliant {:.1} N",
            rigid[0],
            compliant[0]
        );
    }
}

#[test]
fn in_free_air_the_compliant_arm_follows_its_commands_as_the_rigid_one_does() {
    let (mut rigid, mut compliant) = (cell(false), cell(true));
    for cell in [&mut rigid, &mut compliant] {
        cell.reset(7, &ResetOptions::default());
    }
    let path = [Vector3::new(0.0, 0.05, 0.0), Vector3::new(0.03, 0.0, -0.04), Vector3::new(-0.05, -0.02, 0.02)];
    for v in path {
        // The tool's inertia deflects the arm a little while it speeds up (0.34 mm at most: the
        // wrist carries the tool's whole momentum, as `resting.rs` checks; when the wrist was
        // read from the last solver substep of a joint, it carried 44 % of it and the arm
        // strayed 0.15 mm); then it follows.
        let mut gap = 0.0;
        for _ in 0..20 {
            for cell in [&mut rigid, &mut compliant] {
                let c = common::command(cell, v, 0.3, 0.0);
                cell.apply(&c);
                cell.step_tick();
            }
            gap = (rigid.pinch_pose().translation.vector - compliant.pinch_pose().translation.vector).norm();
            assert!(gap < 4e-4, "the pinch points are {:.3} mm apart", gap * 1e3);
        }
        assert!(gap < 1e-5, "after a second at {v:?} m/s the pinch points are {:.3} mm apart", gap * 1e3);
    }
}
