//! Insertion along the hole axis: an aligned peg goes in with 0 and 1 mm lateral offset; at 30°
//! roll it is blocked and the wrist force exceeds 15 N within 1 mm of travel.

mod common;

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use sim_target::{Cell, ResetOptions};

/// Grasps a peg lying along world +y on the face `face` (0: star right, 1: 30° off) and holds it
/// with its tip `standoff` m in front of the hole, offset `lateral` m along world x.
fn hold_before_hole(face: u8, lateral: f64, standoff: f64) -> Cell {
    let mut cell = common::cell();
    let floor = cell.config().layout.basket_floor;
    let peg = Isometry3::from_parts(
        Translation3::new(floor[0], floor[1], floor[2] + 0.0101),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2)
            * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), f64::from(face) * std::f64::consts::FRAC_PI_2),
    );
    cell.reset(1, &ResetOptions { peg_pose: Some(peg), ..ResetOptions::default() });
    let yaw = Some(std::f64::consts::FRAC_PI_2);
    let above = peg.translation.vector + Vector3::new(0.0, 0.0, 0.08);
    common::move_to(&mut cell, above, yaw, 0.05, -1.0, 200);
    // Grasp at the centre of mass (along world +y here), so gravity does not turn the peg.
    let com = f64::from(sim_target::geometry::peg_center_of_mass()) / 1000.0;
    common::move_to(&mut cell, peg.translation.vector + Vector3::new(0.0, com, 0.012), yaw, 0.02, -1.0, 200);
    common::fingers_only(&mut cell, 1.0, 20);
    assert!(cell.state().gripper.object_detected, "no grasp");
    let lifted = cell.pinch_pose().translation.vector + Vector3::new(0.0, 0.0, 0.14);
    common::move_to(&mut cell, lifted, yaw, 0.05, 0.0, 200);
    // Put the tip where it should be, from the peg's actual pose in the grasp.
    let goal = cell.hole_entrance().coords + Vector3::new(lateral, -standoff, 0.0);
    for _ in 0..3 {
        let target = cell.pinch_pose().translation.vector + goal - cell.tip_point().coords;
        common::move_to(&mut cell, target, yaw, 0.03, 0.0, 300);
    }
    cell
}

/// Pushes along the hole axis at `speed` for up to `ticks`, holding x and z; returns the depth
/// reached and, if the force limit was crossed, the travel from the tip reaching the wall's face
/// to crossing it.
fn push(cell: &mut Cell, speed: f64, ticks: u32) -> (f64, Option<f64>) {
    let hold = cell.pinch_pose().translation.vector;
    // The pinch point's last position before the tip reached the wall's face (conservative:
    // the travel counts from up to one tick before the contact).
    let mut before_contact = cell.pinch_pose().translation.vector.y;
    for _ in 0..ticks {
        if cell.inserted_depth() < 0.0 {
            before_contact = cell.pinch_pose().translation.vector.y;
        }
        let p = cell.pinch_pose().translation.vector;
        let v = Vector3::new(2.0 * (hold.x - p.x), speed, 2.0 * (hold.z - p.z));
        let c = common::command(cell, v, 0.0, 0.0);
        cell.apply(&c);
        cell.step_tick();
        let s = cell.state();
        let force = s.wrench.force.iter().map(|f| f.abs()).fold(0.0, f64::max);
        if force > 15.0 {
            return (cell.inserted_depth(), Some(cell.pinch_pose().translation.vector.y - before_contact));
        }
        if cell.inserted_depth() > 0.025 {
            break;
        }
    }
    (cell.inserted_depth(), None)
}

#[test]
fn aligned_peg_enters_with_0_and_1_mm_offset() {
    for lateral in [0.0, 0.001, -0.001] {
        let mut cell = hold_before_hole(0, lateral, 0.01);
        let (depth, blocked) = push(&mut cell, 0.01, 200);
        assert!(
            blocked.is_none(),
            "offset {lateral}: blocked at depth {depth}, axis {:?} tip {:?} mis {}",
            cell.peg_pose().rotation * Vector3::x(),
            cell.tip_point() - cell.hole_entrance(),
            sim_target::truth::star_misalignment(&cell.peg_pose())
        );
        assert!(depth >= 0.020, "offset {lateral}: only {depth} m deep");
        println!("offset {:+.1} mm: depth {:.1} mm", lateral * 1e3, depth * 1e3);
    }
}

#[test]
fn rolled_peg_is_blocked_and_the_wrist_force_rises_fast() {
    let mut cell = hold_before_hole(1, 0.0, 0.01);
    assert_eq!(cell.tip_orientation(), sim_target::TipOrientation::Wrong);
    let (depth, travel) = push(&mut cell, 0.005, 200);
    let travel = travel.expect("the wrist force never exceeded 15 N");
    assert!(depth < 0.003, "the rolled peg entered {depth} m");
    assert!(travel <= 0.001, "15 N only after {travel} m of travel");
    println!("rolled: blocked at depth {:.2} mm, 15 N after {:.2} mm of travel", depth * 1e3, travel * 1e3);
}
