//! The wrist sensor's load, from the tool's momentum and the contacts on it.
//!
//! The palm is a kinematic body rigid on the wrist (it moves with the arm), so no joint carries
//! the load for the solver to report. What the tool (palm and fingers) exerts on the
//! sensor follows from Newton's laws instead: the wrist holds the tool against gravity, against
//! every contact on it, and accelerates it. Over one physics step, for each tool body of mass m,
//! centre of mass c, inertia I, velocities v and ω:
//!
//! - force on the sensor: Σ m (g − Δv/Δt) + Σ contact impulses / Δt;
//! - torque about the sensor's origin o: Σ [(c − o) × m (g − Δv/Δt) − I Δω/Δt − ω × I ω]
//!   + Σ (p − o) × contact impulse / Δt, each contact's impulse applied at its point p.
//!
//! Contacts come from the solver's impulses summed over the step's substeps, so the reading is
//! the step's mean load; the contacts between the tool's own parts do not exist (the collision
//! groups keep them apart) and the joints between them are internal.

use nalgebra::{Matrix3, Point3, Vector3};
use rapier3d::prelude::*;
use rapier3d::utils::OrthonormalBasis;

use crate::world::{Bodies, MM, to_si, to_si_pose};

/// Linear (m/s) and angular (rad/s) velocities of the tool's bodies, world frame.
pub(crate) type ToolVelocities = [(Vector3<f64>, Vector3<f64>); 3];

/// The tool's velocities now (call before a physics step, to difference after it).
pub(crate) fn tool_velocities(world: &PhysicsWorld, bodies: &Bodies) -> ToolVelocities {
    bodies.tool().map(|b| {
        let body = &world.bodies[b];
        (to_si(body.linvel()), angular(body.angvel()))
    })
}

/// The load the tool puts on the sensor over the step just taken (of length `dt`, s, which
/// started at velocities `before`): force (N) then torque about the sensor's origin (N·m), in
/// the sensor frame (the palm's).
pub(crate) fn wrist_load(world: &PhysicsWorld, bodies: &Bodies, before: &ToolVelocities, dt: f64) -> [f64; 6] {
    let sensor = to_si_pose(world.bodies[bodies.palm].position());
    let origin = Point3::from(sensor.translation.vector);
    let gravity = to_si(world.gravity);
    let mut force = Vector3::zeros();
    let mut torque = Vector3::zeros();
    for (handle, (v0, w0)) in bodies.tool().into_iter().zip(before) {
        let body = &world.bodies[handle];
        for &c in body.colliders() {
            let Some(collider) = world.colliders.get(c) else { continue };
            // Inertia: each tool body has its collider's mass (the palm's too, though kinematic).
            let props = collider.mass_properties();
            let pose = to_si_pose(collider.position());
            let mass = f64::from(props.mass());
            let com = pose * Point3::from(to_si(props.local_com));
            let rotation = pose.rotation.to_rotation_matrix();
            let inertia = rotation * inertia_matrix(&props) * rotation.transpose();
            let (v1, w1) = (to_si(body.linvel()), angular(body.angvel()));
            let inertial = mass * (gravity - (v1 - v0) / dt);
            force += inertial;
            torque += (com - origin).cross(&inertial) - inertia * (w1 - w0) / dt - w1.cross(&(inertia * w1));
            // Contacts, each impulse at its point.
            let centre = body.center_of_mass();
            for pair in world.narrow_phase.contact_pairs_with(c) {
                for (impulse, point) in contact_impulses(pair, handle, centre) {
                    let f = impulse / dt;
                    force += f;
                    torque += (point - origin).cross(&f);
                }
            }
        }
    }
    let back = sensor.rotation.inverse();
    let force = back * force;
    let torque = back * torque;
    [force.x, force.y, force.z, torque.x, torque.y, torque.z]
}

/// Each active contact's impulse on `body` over the last step (kg·m/s, world frame) and its
/// point (m, world frame), from the solver's manifolds; `centre` is the body's centre of mass
/// (world, inside the world's units).
fn contact_impulses(
    pair: &ContactPair,
    body: RigidBodyHandle,
    centre: Vector,
) -> impl Iterator<Item = (Vector3<f64>, Point3<f64>)> {
    pair.solver_manifolds().iter().flat_map(move |m| {
        let first = m.data.rigid_body1 == Some(body);
        // The solver pushes the first body along −normal and rubs it along a basis it derives
        // from that direction; the second body takes the opposite impulse.
        let push = -m.data.normal;
        let t1 = push.orthonormal_vector();
        let t2 = push.cross(t1);
        let sign = if first { 1.0 } else { -1.0 };
        // The solver's lever arms are from the body's centre of mass, except on a side that
        // dominates the other (a kinematic body against a dynamic one), where they are the
        // world point itself.
        let dominance = m.data.relative_dominance;
        let relative = if first { dominance <= 0 } else { dominance >= 0 };
        m.data.solver_contacts.iter().filter_map(move |sc| {
            let d = &m.points.get(sc.contact_indices()[0] as usize)?.data;
            let on_first = push * d.impulse + t1 * d.tangent_impulse.x + t2 * d.tangent_impulse.y;
            let arm = if first { d.solver_dp1 } else { d.solver_dp2 };
            let point = if relative { centre + arm } else { arm };
            Some((to_si(on_first) * sign, Point3::from(to_si(point))))
        })
    })
}

/// An angular velocity out of the world (rad/s either side).
fn angular(w: Vector) -> Vector3<f64> {
    Vector3::new(f64::from(w.x), f64::from(w.y), f64::from(w.z))
}

/// A collider's inertia tensor about its centre of mass, in its own frame, kg·m².
fn inertia_matrix(props: &MassProperties) -> Matrix3<f64> {
    let m = props.reconstruct_inertia_matrix();
    Matrix3::from_fn(|r, c| f64::from(m.col(c)[r])) / (MM * MM)
}
