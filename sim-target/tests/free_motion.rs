//! Coarse steps in free motion (`physics.coarse_free_motion`): the arm follows the same path and
//! the wrist reads the same as with every 1 ms step, and the coarse steps end before the gripper
//! touches anything.

mod common;

use nalgebra::Vector3;
use sim_target::config::PhysicsConfig;
use sim_target::{Cell, CellConfig, ResetOptions};

/// The default cell, and one that takes every 1 ms step.
fn coarse_and_fine() -> (Cell, Cell) {
    let fine = CellConfig {
        physics: PhysicsConfig { coarse_free_motion: false, ..PhysicsConfig::default() },
        ..CellConfig::default()
    };
    (common::cell(), Cell::new(fine).unwrap())
}

fn largest_force(cell: &Cell) -> f64 {
    cell.wrench().force.iter().fold(0.0, |m, f| m.max(f.abs()))
}

#[test]
fn in_free_air_coarse_steps_follow_the_same_path_and_the_wrist_reads_the_same() {
    let (mut coarse, mut fine) = coarse_and_fine();
    for cell in [&mut coarse, &mut fine] {
        cell.reset(7, &ResetOptions::default());
    }
    let path = [Vector3::new(0.0, 0.05, 0.0), Vector3::new(0.03, 0.0, 0.04), Vector3::new(-0.05, -0.02, 0.02)];
    let mut ticks = 0;
    for v in path {
        for _ in 0..20 {
            for cell in [&mut coarse, &mut fine] {
                let c = common::command(cell, v, 0.3, 0.0);
                cell.apply(&c);
                cell.step_tick();
            }
            ticks += 1;
            // The drives integrate every 1 ms in both: the same joint angles, bit for bit.
            assert_eq!(coarse.joint_positions(), fine.joint_positions());
            let gap = (0..3).map(|i| (coarse.wrench().force[i] - fine.wrench().force[i]).abs()).fold(0.0, f64::max);
            // The fingers' jiggle differs a little: within a sixth of the sensor's noise (σ 1.2 N).
            assert!(gap < 0.2, "the wrist readings differ by {gap:.3} N");
        }
    }
    assert_eq!(fine.coarse_steps(), 0);
    // Five sensor periods a tick: the first takes the new command's acceleration in 1 ms steps,
    // most of the others go coarse.
    assert!(coarse.coarse_steps() >= 3 * ticks, "{} coarse steps in {ticks} ticks", coarse.coarse_steps());
}

/// Lowers the open gripper over a peg lying at the basket's centre until a finger touches it,
/// then 1 mm further. Returns the ticks until the touch, and the largest wrist force over the
/// 20 ticks after it.
fn lower_onto_the_peg(cell: &mut Cell) -> (u32, f64) {
    let floor = cell.config().layout.basket_floor;
    let peg = common::peg_along_y(floor);
    cell.reset(1, &ResetOptions { peg_pose: Some(peg), ..ResetOptions::default() });
    // Yawed across the peg, so the fingers come down onto the handle.
    let above = peg.translation.vector + Vector3::new(0.0, 0.0, 0.06);
    common::move_to(cell, above, Some(0.0), 0.05, 0.0, 200);
    let mut ticks = 0;
    while !cell.gripper_touching() && ticks < 400 {
        let c = common::command(cell, Vector3::new(0.0, 0.0, -0.02), 0.0, 0.0);
        cell.apply(&c);
        cell.step_tick();
        ticks += 1;
    }
    let mut worst: f64 = 0.0;
    for k in 0..20 {
        let v = if k == 0 { Vector3::new(0.0, 0.0, -0.02) } else { Vector3::zeros() };
        cell.apply(&common::command(cell, v, 0.0, 0.0));
        cell.step_tick();
        worst = worst.max(largest_force(cell));
    }
    (ticks, worst)
}

#[test]
fn coarse_steps_end_before_the_fingers_touch_the_peg() {
    let (mut coarse, mut fine) = coarse_and_fine();
    let (coarse_ticks, coarse_force) = lower_onto_the_peg(&mut coarse);
    let (fine_ticks, fine_force) = lower_onto_the_peg(&mut fine);
    println!(
        "coarse: touch after {coarse_ticks} ticks, then up to {coarse_force:.2} N ({} coarse steps)",
        coarse.coarse_steps()
    );
    println!("fine: touch after {fine_ticks} ticks, then up to {fine_force:.2} N");
    assert!(coarse.coarse_steps() > 0);
    assert!(fine_ticks < 400, "the fingers never reached the peg");
    assert_eq!(coarse_ticks, fine_ticks);
    assert!(
        (coarse_force - fine_force).abs() < 0.1 * fine_force.max(1.0),
        "{coarse_force:.2} N against {fine_force:.2} N"
    );
}
