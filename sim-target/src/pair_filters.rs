//! The cell's physics hook: it skips, in the narrow phase, pairs that cannot touch in the coming
//! step, so the step is what it would have been without it.
//!
//! Two kinds of pair ask it (their colliders carry the filter hook):
//!
//! - the peg and the socket, skipped by [`PegSocketFilter`];
//! - a finger and a box of the scenery (the table, the basket's floor and its slopes), skipped
//!   while one face of the box has the whole finger beyond it by more than the narrow phase's
//!   prediction distance plus what any point of the finger can travel in the step (the room the
//!   socket's filter asks for, for continuous collision detection; the fingers have none, so
//!   for them it is only to spare: contacts come from the poses at the step's start). The fingers
//!   hang near the basket's floor and slopes whenever they grasp, and the narrow phase built a
//!   box–box manifold for each such pair every step, though in the scripted episodes none of
//!   them touched. The test is the separating-axis test on the box's three face normals: the box
//!   lies behind each of its face planes, so a finger wholly beyond one by a gap is at least that
//!   gap from the box.

use rapier3d::math::{Matrix, Vector};
use rapier3d::prelude::*;

use crate::peg_socket::{PegSocketFilter, ROUNDING};

/// The physics hook of every step of the cell's world.
pub(crate) struct PairFilters {
    /// The peg–socket pair's filter.
    socket: PegSocketFilter,
    /// The socket's collider: its pairs go to `socket`.
    socket_collider: ColliderHandle,
    /// Below this distance between two shapes the narrow phase may make a contact point, mm.
    margin: f32,
    /// The length of the step about to be taken, s.
    step: f32,
}

impl PairFilters {
    /// The hook for the socket at `socket_collider` with its filter, and the narrow phase's
    /// `prediction_distance` (mm).
    pub(crate) fn new(socket: PegSocketFilter, socket_collider: ColliderHandle, prediction_distance: f32) -> Self {
        Self { socket, socket_collider, margin: prediction_distance + ROUNDING, step: 0.0 }
    }

    /// Sets the length of the step about to be taken, s.
    pub(crate) fn set_step(&mut self, dt: f64) {
        self.socket.set_step(dt);
        self.step = dt as f32;
    }

    /// Whether the pair is a moving box (a finger) and a fixed box of the scenery with the
    /// moving one wholly beyond a face of the fixed one, by more than the margin and its travel
    /// in the step.
    fn box_clear_of_scenery_box(&self, context: &PairFilterContext) -> bool {
        let colliders = [context.collider1, context.collider2].map(|c| context.colliders.get(c));
        let [Some(first), Some(second)] = colliders else { return false };
        let fixed = |c: &Collider| c.parent().and_then(|b| context.bodies.get(b)).is_some_and(|b| b.is_fixed());
        let (moving, scenery) = match (fixed(first), fixed(second)) {
            (false, true) => (first, second),
            (true, false) => (second, first),
            _ => return false,
        };
        let (Some(body), Some(moving_box), Some(scenery_box)) = (
            moving.parent().and_then(|b| context.bodies.get(b)),
            moving.shape().as_cuboid(),
            scenery.shape().as_cuboid(),
        ) else {
            return false;
        };
        let reach = (moving.position().translation - body.center_of_mass()).length() + moving_box.half_extents.length();
        let travel = (body.linvel().length() + body.angvel().length() * reach) * self.step;
        // The moving box in the scenery box's frame: its centre, and its half-extent along each
        // of the scenery box's axes.
        let relative = scenery.position().inv_mul(moving.position());
        let extent = Matrix::from_quat(relative.rotation).abs() * moving_box.half_extents;
        let gap: Vector = relative.translation.abs() - extent - scenery_box.half_extents;
        gap.max_element() > self.margin + travel
    }
}

impl PhysicsHooks for PairFilters {
    fn filter_contact_pair(&self, context: &PairFilterContext) -> Option<SolverFlags> {
        let skip = if context.collider1 == self.socket_collider || context.collider2 == self.socket_collider {
            self.socket.skips(context)
        } else {
            self.box_clear_of_scenery_box(context)
        };
        if skip { None } else { Some(SolverFlags::default()) }
    }
}

#[cfg(test)]
mod tests {
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use rapier3d::math::{Pose, Rotation};
    use rapier3d::parry::query;

    use super::*;

    const PREDICTION: f32 = 0.5;
    const STEP: f64 = 0.001;

    /// The filter's answer for a finger-sized box at `pose` moving at `velocity` (mm/s) against a
    /// fixed box, and the distance between the two.
    fn ask(filters: &PairFilters, pose: Pose, velocity: Vector, scenery_dynamic: bool) -> (bool, f32) {
        let (mut bodies, mut colliders) = (RigidBodySet::new(), ColliderSet::new());
        let scenery_body = if scenery_dynamic { RigidBodyBuilder::dynamic() } else { RigidBodyBuilder::fixed() };
        let scenery_body = bodies.insert(scenery_body);
        let tilt = Pose::from_parts(Vector::new(0.0, 0.0, -50.0), Rotation::from_rotation_x(0.3));
        let scenery = ColliderBuilder::cuboid(100.0, 100.0, 50.0).position(tilt).build();
        let scenery = colliders.insert_with_parent(scenery, scenery_body, &mut bodies);
        let finger_body = bodies.insert(RigidBodyBuilder::dynamic().pose(pose).linvel(velocity));
        let finger = ColliderBuilder::cuboid(11.0, 4.0, 34.0).translation(Vector::new(0.0, 20.0, 0.0)).build();
        let finger = colliders.insert_with_parent(finger, finger_body, &mut bodies);
        let context = PairFilterContext {
            bodies: &bodies,
            colliders: &colliders,
            collider1: finger,
            collider2: scenery,
            rigid_body1: Some(finger_body),
            rigid_body2: Some(scenery_body),
        };
        let skipped = filters.filter_contact_pair(&context).is_none();
        let (a, b) = (&colliders[finger], &colliders[scenery]);
        let distance =
            query::distance(a.position(), a.shape(), b.position(), b.shape()).expect("boxes have a distance").distance;
        (skipped, distance)
    }

    #[test]
    fn a_finger_and_a_box_of_the_scenery_are_skipped_only_farther_apart_than_the_margin_and_the_travel() {
        let socket = PegSocketFilter::new(RigidBodyHandle::invalid(), Vector::ZERO, PREDICTION);
        let mut filters = PairFilters::new(socket, ColliderHandle::invalid(), PREDICTION);
        filters.set_step(STEP);
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let (mut skipped, mut near) = (0, 0);
        for _ in 0..4000 {
            // Around the tilted box's top face, turned any way, moving at up to 2 m/s.
            let position = Vector::new(
                rng.random_range(-130.0..130.0),
                rng.random_range(-130.0..130.0),
                rng.random_range(-20.0..70.0),
            );
            let turn =
                Vector::new(rng.random_range(-3.2..3.2), rng.random_range(-3.2..3.2), rng.random_range(-3.2..3.2));
            let velocity =
                Vector::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0))
                    * 2000.0;
            let (skip, distance) =
                ask(&filters, Pose::from_parts(position, Rotation::from_scaled_axis(turn)), velocity, false);
            let travel = velocity.length() * STEP as f32;
            assert!(
                !skip || distance > PREDICTION + travel,
                "skipped {distance} mm apart, moving {travel} mm in the step"
            );
            skipped += usize::from(skip);
            near += usize::from(distance < PREDICTION + travel);
        }
        // Most poses well clear of the box are skipped; some poses touch it.
        assert!(skipped > 1500 && near > 200, "{skipped} skipped, {near} within the margin, of 4000");
        // A finger resting 1 mm over the box is skipped still, and moving down at 1 m/s is not;
        // nor is a pair with a body that moves (the peg's).
        // Square to the box, the finger's collider 1 mm over its top face's centre.
        let over = Pose::from_parts(
            Vector::new(0.0, 0.0, -50.0) + Rotation::from_rotation_x(0.3) * Vector::new(0.0, -20.0, 85.0),
            Rotation::from_rotation_x(0.3),
        );
        assert!(ask(&filters, over, Vector::ZERO, false).0);
        assert!(!ask(&filters, over, Vector::new(0.0, 0.0, -1000.0), false).0);
        assert!(!ask(&filters, over, Vector::ZERO, true).0);
    }
}
