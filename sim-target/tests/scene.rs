//! The viewers' scene: meshes of every part from the physics world, and the parts' poses rebuilt
//! from what the robot reports agreeing with the simulated bodies.

mod common;

use nalgebra::{Isometry3, Vector3};
use sim_target::geometry::{HANDLE_HALF, TIP_END_X};
use sim_target::scene::{Part, PartPoses, Scenery, meshes};
use sim_target::{Cell, ResetOptions};

fn bounds(vertices: &[[f32; 3]]) -> ([f32; 3], [f32; 3]) {
    vertices.iter().fold(([f32::MAX; 3], [f32::MIN; 3]), |(lo, hi), v| {
        (std::array::from_fn(|i| lo[i].min(v[i])), std::array::from_fn(|i| hi[i].max(v[i])))
    })
}

#[test]
fn every_part_has_a_mesh_of_its_real_size() {
    let cell = common::cell();
    let parts = meshes(&cell);
    let links = parts.iter().filter(|m| matches!(m.part, Part::Link(_))).count();
    // The base and the seven moving links; the fixed links ride on them.
    assert_eq!(links, 8, "{:?}", parts.iter().map(|m| m.part).collect::<Vec<_>>());
    for part in
        Scenery::ALL.map(Part::Scenery).into_iter().chain([Part::Palm, Part::Finger(0), Part::Finger(1), Part::Peg])
    {
        assert!(parts.iter().any(|m| m.part == part), "no mesh for {part:?}");
    }
    for mesh in &parts {
        assert!(!mesh.triangles.is_empty(), "{:?} has no triangles", mesh.part);
        let n = mesh.vertices.len() as u32;
        assert!(mesh.triangles.iter().flatten().all(|&i| i < n), "{:?} indexes past its vertices", mesh.part);
        assert!(mesh.vertices.iter().flatten().all(|v| v.is_finite()));
    }
    let mesh = |part| parts.iter().find(|m| m.part == part).expect("listed above");
    // The peg, in its own frame: the handle from −40 mm to the star's end at +75 mm along x.
    let (lo, hi) = bounds(&mesh(Part::Peg).vertices);
    assert!(
        (lo[0] * 1000.0 + HANDLE_HALF[0]).abs() < 1e-3 && (hi[0] * 1000.0 - TIP_END_X).abs() < 1e-3,
        "{lo:?} {hi:?}"
    );
    assert!((hi[1] * 1000.0 - HANDLE_HALF[1]).abs() < 1e-3, "{hi:?}");
    // The socket's wall, in the world: 140 mm wide around the hole, 30 mm deep from its entrance.
    let entrance = cell.config().layout.hole_entrance;
    let (lo, hi) = bounds(&mesh(Part::Scenery(Scenery::Socket)).vertices);
    assert!(((hi[0] - lo[0]) - 0.140).abs() < 1e-4, "{lo:?} {hi:?}");
    assert!((f64::from(lo[1]) - entrance[1]).abs() < 1e-4 && ((hi[1] - lo[1]) - 0.030).abs() < 1e-4, "{lo:?} {hi:?}");
}

#[test]
fn poses_from_the_readings_match_the_simulated_bodies() {
    let mut cell = common::cell();
    cell.reset(3, &ResetOptions::default());
    // Move away from the start posture and half close the fingers in free air.
    let target = cell.pinch_pose().translation.vector + Vector3::new(0.05, -0.04, -0.03);
    common::move_to(&mut cell, target, None, 0.05, 0.0, 60);
    common::fingers_only(&mut cell, 0.4, 8);
    let state = cell.state();
    let joints = state.joints.map(|j| j.position);
    assert!(state.gripper.angle > 0.15, "the fingers did not close: {}", state.gripper.angle);
    let poses = PartPoses::new(cell.arm_model(), &joints, state.gripper.angle, state.peg);
    for mesh in meshes(&cell) {
        let (expected, got): (Isometry3<f64>, Isometry3<f64>) = (cell.part_pose(mesh.part), poses.of(mesh.part));
        let offset = (expected.translation.vector - got.translation.vector).norm();
        let angle = expected.rotation.angle_to(&got.rotation);
        assert!(offset < 5e-4 && angle < 5e-3, "{:?}: {:.2} mm, {angle:.4} rad", mesh.part, offset * 1000.0);
    }
}

#[test]
fn unknown_parts_fall_back_to_the_world_frame() {
    let cell: Cell = common::cell();
    let poses = PartPoses::new(cell.arm_model(), &[0.0; 7], f64::NAN, Isometry3::identity());
    assert_eq!(poses.of(Part::Link(999)), Isometry3::identity());
    assert!(poses.of(Part::Finger(7)).translation.vector.iter().all(|v| v.is_finite()));
}
