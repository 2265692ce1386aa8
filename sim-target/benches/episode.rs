//! Ticks per second of the cell in the phases of a scripted episode, as real-time factors.
//!
//! `cargo bench -p sim-target --bench episode`: criterion's median per tick for free motion
//! (peg resting), carrying (peg grasped and lifted) and inserting (pushing into the hole), then a
//! whole 600-tick scripted episode timed end to end.

#[path = "../tests/common/mod.rs"]
mod common;

use std::hint::black_box;
use std::time::{Duration, Instant};

use criterion::Criterion;
use nalgebra::Vector3;
use sim_target::{Cell, ResetOptions};

const YAW: Option<f64> = Some(std::f64::consts::FRAC_PI_2);

fn grasped() -> Cell {
    let mut cell = common::cell();
    let floor = cell.config().layout.basket_floor;
    let peg = common::peg_along_y(floor);
    cell.reset(1, &ResetOptions { peg_pose: Some(peg), ..ResetOptions::default() });
    let com = f64::from(sim_target::geometry::peg_center_of_mass()) / 1000.0;
    common::move_to(&mut cell, peg.translation.vector + Vector3::new(0.0, com, 0.08), YAW, 0.05, -1.0, 200);
    common::move_to(&mut cell, peg.translation.vector + Vector3::new(0.0, com, 0.012), YAW, 0.05, -1.0, 200);
    common::fingers_only(&mut cell, 1.0, 20);
    let lifted = cell.pinch_pose().translation.vector + Vector3::new(0.0, 0.0, 0.14);
    common::move_to(&mut cell, lifted, YAW, 0.05, 0.0, 200);
    cell
}

fn before_hole(mut cell: Cell) -> Cell {
    let goal = cell.hole_entrance().coords + Vector3::new(0.0, -0.005, 0.0);
    for _ in 0..3 {
        let target = cell.pinch_pose().translation.vector + goal - cell.tip_point().coords;
        common::move_to(&mut cell, target, YAW, 0.05, 0.0, 300);
    }
    cell
}

/// Times `ticks` ticks of `drive` (which sets the command for tick k) and returns the time.
fn run(cell: &mut Cell, ticks: u64, mut drive: impl FnMut(&Cell, u64) -> sim_target::CellCommand) -> Duration {
    let mut total = Duration::ZERO;
    for k in 0..ticks {
        let c = drive(cell, k);
        cell.apply(&c);
        let t = Instant::now();
        cell.step_tick();
        total += t.elapsed();
    }
    total
}

fn main() {
    let mut c = Criterion::default().configure_from_args().sample_size(20);
    let mut free = common::cell();
    c.bench_function("tick_free_motion", |b| {
        b.iter_custom(|n| {
            run(&mut free, n, |cell, k| {
                let phase = k as f64 * 0.05;
                common::command(cell, Vector3::new(0.03 * phase.sin(), 0.03 * phase.cos(), 0.0), 0.0, 0.0)
            })
        })
    });
    let mut carrying = grasped();
    c.bench_function("tick_carrying", |b| {
        b.iter_custom(|n| {
            run(&mut carrying, n, |cell, k| {
                let phase = k as f64 * 0.05;
                common::command(cell, Vector3::new(0.02 * phase.sin(), 0.02 * phase.cos(), 0.0), 0.0, 0.0)
            })
        })
    });
    let mut inserting = before_hole(grasped());
    c.bench_function("tick_inserting", |b| {
        b.iter_custom(|n| {
            // Slide 5–20 mm deep and back, at 5 mm/s.
            run(&mut inserting, n, |cell, _| {
                let depth = cell.inserted_depth();
                let dir = if depth > 0.02 {
                    -1.0
                } else if depth < 0.005 {
                    1.0
                } else {
                    0.0
                };
                let v = if dir == 0.0 { 0.005 } else { 0.005 * dir };
                common::command(cell, Vector3::new(0.0, v, 0.0), 0.0, 0.0)
            })
        })
    });
    c.final_summary();

    // A whole scripted episode, 600 ticks: grasp, lift, carry to the hole, insert 20 mm, hold.
    let t = Instant::now();
    let mut cell = before_hole(grasped());
    while cell.inserted_depth() < 0.02 {
        let c = common::command(&cell, Vector3::new(0.0, 0.01, 0.0), 0.0, 0.0);
        cell.apply(&c);
        cell.step_tick();
    }
    let used = (cell.state().time / 0.05).round() as u64;
    run(&mut cell, 600u64.saturating_sub(used), |cell, _| common::command(cell, Vector3::zeros(), 0.0, 0.0));
    let wall = t.elapsed().as_secs_f64();
    let sim = cell.state().time;
    println!(
        "scripted episode: {wall:.2} s wall for {sim:.1} s simulated ({used} ticks to insertion): {:.1}× real time",
        sim / wall
    );
    black_box(cell.inserted_depth());
}
