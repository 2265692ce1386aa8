//! Grasping: the peg stays in the grasp while lifted, carried and turned; the gripper detects it.

mod common;

use nalgebra::Vector3;
use sim_target::ResetOptions;

#[test]
fn grasped_peg_stays_in_the_grasp_while_lifted_and_carried() {
    let mut cell = common::cell();
    let floor = cell.config().layout.basket_floor;
    cell.reset(1, &ResetOptions { peg_pose: Some(common::peg_along_y(floor)), ..ResetOptions::default() });
    let peg = cell.peg_pose().translation.vector;
    common::move_to(&mut cell, peg + Vector3::new(0.0, 0.0, 0.08), Some(std::f64::consts::FRAC_PI_2), 0.05, -1.0, 200);
    common::move_to(&mut cell, peg + Vector3::new(0.0, 0.0, 0.012), Some(std::f64::consts::FRAC_PI_2), 0.02, -1.0, 200);
    assert!(!cell.state().gripper.object_detected);
    let mut ticks = 0;
    while !cell.state().gripper.object_detected {
        common::fingers_only(&mut cell, 1.0, 1);
        ticks += 1;
        assert!(ticks < 40, "no grasp detected after {ticks} ticks");
    }
    common::fingers_only(&mut cell, 0.0, 4);
    let grasped = cell.pinch_pose().inverse() * cell.peg_pose();
    let state = cell.state();
    assert!(state.gripper.force > 15.0 && state.gripper.force < 22.0, "grip force {}", state.gripper.force);
    assert!((state.gripper.angle - 0.8 * (1.0 - 0.020 / 0.085)).abs() < 0.02, "finger angle {}", state.gripper.angle);

    // Lift 10 cm, then carry sideways (away from the socket) at 5 cm/s for 5 s.
    let lift = cell.pinch_pose().translation.vector + Vector3::new(0.0, 0.0, 0.10);
    common::move_to(&mut cell, lift, None, 0.05, 0.0, 100);
    let before_carry = cell.pinch_pose().inverse() * cell.peg_pose();
    for _ in 0..100 {
        let c = common::command(&cell, Vector3::new(0.0, -0.05, 0.0), 0.0, 0.0);
        cell.apply(&c);
        cell.step_tick();
        let g = cell.state().gripper;
        assert!(g.object_detected, "{g:?}");
    }
    let after = cell.pinch_pose().inverse() * cell.peg_pose();
    let slip_total = (after.translation.vector - grasped.translation.vector).norm();
    let slip_carry = (after.translation.vector - before_carry.translation.vector).norm();
    assert!(slip_carry <= 0.002, "slip while carrying {slip_carry} m");
    assert!(slip_total <= 0.002, "slip since the grasp {slip_total} m");
    assert!(cell.peg_pose().translation.vector.z > 0.17, "the peg was not lifted");
    // Held still, the pads' friction carries the peg: the wrist (zeroed with the gripper empty)
    // reads the peg's weight, straight down.
    for _ in 0..20 {
        cell.apply(&common::command(&cell, Vector3::zeros(), 0.0, 0.0));
        cell.step_tick();
    }
    let volume = sim_target::geometry::peg_mass_properties(1.0).mass();
    let weight = f64::from(volume) * 1e-9 * cell.config().peg.density * 9.81;
    let load = cell.sensor_pose().rotation * Vector3::from(cell.wrench().force);
    assert!(
        (load - Vector3::new(0.0, 0.0, -weight)).norm() < 0.05 * weight,
        "holding a {weight:.3} N peg still, the wrist reads {load:?} N"
    );
    println!("slip: {:.3} mm while carrying, {:.3} mm since the grasp", slip_carry * 1e3, slip_total * 1e3);

    // Turning and tilting the wrist, the fingers turn with the palm under the peg's load, and
    // the grasp holds.
    let twist = common::turn_wrist(&mut cell, 10);
    assert!(twist < 1e-4, "a finger turned {twist:.2e} rad against the palm");
    assert!(cell.state().gripper.object_detected, "the grasp was lost while the wrist turned");
}
