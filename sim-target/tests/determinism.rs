//! The same seed and commands give a bit-identical cell after 600 ticks, in one process and
//! across two processes.

mod common;

use std::process::Command;

use nalgebra::Vector3;
use sim_target::{Cell, ResetOptions};

/// Runs 600 ticks of a fixed command pattern from `seed` and hashes every bit of the state.
fn run(seed: u64) -> u64 {
    let mut cell: Cell = common::cell();
    cell.reset(seed, &ResetOptions::default());
    let mut hash = 0xcbf2_9ce4_8422_2325u64;
    let mut mix = |x: f64| {
        for b in x.to_bits().to_le_bytes() {
            hash = (hash ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3);
        }
    };
    for tick in 0..600u32 {
        let phase = f64::from(tick) * 0.05;
        let v = Vector3::new(0.02 * phase.sin(), 0.02 * (0.7 * phase).cos(), -0.01 * (0.3 * phase).sin());
        let c = common::command(&cell, v, 0.2 * phase.cos(), if tick % 200 < 100 { 1.0 } else { -1.0 });
        cell.apply(&c);
        cell.step_tick();
        let s = cell.state();
        for j in s.joints {
            mix(j.position);
            mix(j.velocity);
            mix(j.torque);
        }
        s.wrench.force.iter().chain(&s.wrench.torque).for_each(|&f| mix(f));
        mix(s.gripper.angle);
        let peg = s.peg;
        peg.translation.vector.iter().chain(peg.rotation.coords.iter()).for_each(|&x| mix(x));
    }
    hash
}

#[test]
fn same_seed_same_cell_in_one_process() {
    let a = run(42);
    let b = run(42);
    assert_eq!(a, b);
    assert_ne!(a, run(43), "a different seed should give a different run");
}

#[test]
fn same_seed_same_cell_across_processes() {
    if let Ok(seed) = std::env::var("SIM_DETERMINISM_CHILD") {
        println!("hash={}", run(seed.parse().unwrap()));
        return;
    }
    let out = Command::new(std::env::current_exe().unwrap())
        .args(["--exact", "same_seed_same_cell_across_processes", "--nocapture"])
        .env("SIM_DETERMINISM_CHILD", "42")
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let child: u64 = stdout
        .lines()
        .find_map(|l| l.strip_prefix("hash="))
        .unwrap_or_else(|| panic!("child printed no hash: {stdout}"))
        .parse()
        .unwrap();
    assert_eq!(child, run(42));
}
