//! Skipping the peg–socket pair in the narrow phase while no part of the peg is near the wall.
//!
//! The socket is six convex prisms around the star hole and the peg's tip three convex bars
//! (seven hulls until 2026-12-25). While the tip is in the hole or just in front of it, their
//! bounding boxes overlapped in up to 16 pairs, and the narrow phase ran GJK on every one each
//! step, about a tenth of a scripted episode's time, though no contact came of any of them
//! while the tip was centred in the hole. This filter skips the pair whenever a cheap bound
//! shows every part of the peg farther from the wall than the distance within which the narrow
//! phase makes contact points, so the step is what it would have been without it:
//!
//! - the handle lies wholly in front of the wall (its eight corners do);
//! - and the tip lies wholly in front of it too, or within the hole with room to the walls.
//!
//! The room asked for is the prediction distance plus the farthest any point of the peg can
//! travel in the step, because continuous collision detection asks the hook too, about the
//! peg's sweep over the step.
//!
//! The tip test: the walls run along the hole's axis, so what matters is where each point of the
//! tip lies across the hole. Centred on the axis, aligned with it, and its points in the hole's
//! points, every point of the tip clears the walls by [`geometry::aligned_tip_clearance`]. The
//! tip as it is differs from that reference by a map affine in the peg's coordinates (its
//! pose, projected across the hole), so the farthest any of its points lies from its place in
//! the reference is reached at a vertex of the tip's hull: one of its six star points at its
//! base or at its end. Whatever that distance takes off the aligned clearance leaves the tip's
//! clearance to the walls.

use rapier3d::prelude::*;

use crate::geometry::{self, HANDLE_HALF, STAR_PITCH, STAR_POINT_RADIUS, TIP_END_X};

/// Added to the narrow phase's prediction distance for rounding in the world's `f32`, mm.
pub(crate) const ROUNDING: f32 = 0.02;

/// The filter that skips the peg–socket pair while the peg cannot touch the socket. The cell's
/// physics hook (`crate::pair_filters`) asks it about the socket's pairs, with the peg and with
/// the fingers; it lets the fingers' through.
pub(crate) struct PegSocketFilter {
    peg: RigidBodyHandle,
    /// The hole frame's origin in the world: the hole's centre at the wall's front face. The hole
    /// frame is the world's, moved there: the hole's axis runs along +y into the wall.
    hole: Vector,
    /// Below this distance from the wall a part of the peg may get a contact point, mm.
    margin: f32,
    /// The tip's clearance to the walls when aligned in the hole, mm.
    aligned_clearance: f32,
    /// The farthest point of the peg from its centre of mass, mm.
    reach: f32,
    /// The length of the step about to be taken, s.
    step: f32,
}

impl PegSocketFilter {
    /// The filter for `peg` and the hole at `hole` (world, mm), with the narrow phase's
    /// `prediction_distance` (mm).
    pub(crate) fn new(peg: RigidBodyHandle, hole: Vector, prediction_distance: f32) -> Self {
        Self {
            peg,
            hole,
            margin: prediction_distance + ROUNDING,
            aligned_clearance: geometry::aligned_tip_clearance(),
            reach: peg_reach(),
            step: 0.0,
        }
    }

    /// Sets the length of the step about to be taken, s.
    pub(crate) fn set_step(&mut self, dt: f64) {
        self.step = dt as f32;
    }

    /// Whether no part of the peg at `pose` (world, mm) is within the margin of the socket, nor
    /// comes within it by moving up to `travel` (mm).
    fn clear(&self, pose: &Pose, travel: f32) -> bool {
        let margin = self.margin + travel;
        let in_hole = |p: Vector| pose.transform_point(p) - self.hole;
        let [hx, hy, hz] = HANDLE_HALF;
        let handle_in_front = (0..8).all(|k| {
            let corner = Vector::new(
                if k & 1 == 0 { -hx } else { hx },
                if k & 2 == 0 { -hy } else { hy },
                if k & 4 == 0 { -hz } else { hz },
            );
            in_hole(corner).y < -margin
        });
        if !handle_in_front {
            return false;
        }
        // The tip's star points at its base (k < 6) and its end, in the hole frame.
        let points: [Vector; 12] = std::array::from_fn(|k| {
            let angle = (k % 6) as f32 * STAR_PITCH;
            let x = if k < 6 { HANDLE_HALF[0] } else { TIP_END_X };
            in_hole(Vector::new(x, STAR_POINT_RADIUS * angle.cos(), STAR_POINT_RADIUS * angle.sin()))
        });
        if points.iter().all(|p| p.y < -margin) {
            return true;
        }
        self.farthest_from_aligned(&points) < self.aligned_clearance - margin
    }

    /// How far across the hole any of the tip's star `points` (base then end, hole frame) lies
    /// from its place with the tip aligned: centred, its point 0 in the hole's point nearest to
    /// where it is, its points turning the way they turn now.
    fn farthest_from_aligned(&self, points: &[Vector; 12]) -> f32 {
        let across = |p: Vector| (p.x, p.z);
        let centre = (points[6..].iter().fold(Vector::ZERO, |s, &p| s + p)) / 6.0;
        let (first, next) = (points[6] - centre, points[7] - centre);
        let roll = first.z.atan2(first.x);
        let nearest = (roll / STAR_PITCH).round();
        // Seen from the hole, the star's points turn towards +z or away from it.
        let turn = if first.x * next.z - first.z * next.x >= 0.0 { 1.0 } else { -1.0 };
        points
            .iter()
            .enumerate()
            .map(|(k, &p)| {
                let angle = (nearest + turn * (k % 6) as f32) * STAR_PITCH;
                let aligned = (STAR_POINT_RADIUS * angle.cos(), STAR_POINT_RADIUS * angle.sin());
                let (x, z) = across(p);
                (x - aligned.0).hypot(z - aligned.1)
            })
            .fold(0.0, f32::max)
    }

    /// Whether a pair of the socket's (`context`) is the peg's, with the peg unable to touch the
    /// socket in the step.
    pub(crate) fn skips(&self, context: &PairFilterContext) -> bool {
        let with_peg = context.rigid_body1 == Some(self.peg) || context.rigid_body2 == Some(self.peg);
        with_peg
            && context.bodies.get(self.peg).is_some_and(|peg| {
                let travel = (peg.linvel().length() + peg.angvel().length() * self.reach) * self.step;
                self.clear(peg.position(), travel)
            })
    }
}

/// The farthest any point of the peg lies from its centre of mass (on its long axis), mm: a
/// handle's corner at one end or the other, as far out as any point of the tip.
fn peg_reach() -> f32 {
    let com = geometry::peg_center_of_mass();
    let along = (TIP_END_X - com).max(HANDLE_HALF[0] + com);
    along.hypot(HANDLE_HALF[1].hypot(HANDLE_HALF[2]))
}

#[cfg(test)]
mod tests {
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use rapier3d::parry::query;

    use super::*;

    const HOLE: Vector = Vector::new(620.0, 250.0, 190.0);
    const PREDICTION: f32 = 0.5;

    /// The peg with its tip's end at `end` in the hole frame, its axis along the hole's turned by
    /// `tilt` (a rotation vector, rad), rolled `roll` about the axis.
    fn peg_pose(end: Vector, roll: f32, tilt: Vector) -> Pose {
        // The peg's x (the tip) along the hole's +y, then rolled about it and tilted.
        let rotation = Rotation::from_scaled_axis(tilt)
            * Rotation::from_rotation_y(roll)
            * Rotation::from_rotation_z(std::f32::consts::FRAC_PI_2);
        let translation = HOLE + end - rotation * Vector::new(TIP_END_X, 0.0, 0.0);
        Pose::from_parts(translation, rotation)
    }

    #[test]
    fn the_pair_is_skipped_only_where_the_peg_is_farther_from_the_socket_than_the_prediction() {
        let filter = PegSocketFilter::new(RigidBodyHandle::invalid(), HOLE, PREDICTION);
        let peg = SharedShape::compound(geometry::peg_shapes());
        let socket = SharedShape::compound(geometry::socket_shapes([-70.0, 70.0], [-190.0, 70.0]));
        let socket_pose = Pose::from_translation(HOLE);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let (mut skipped, mut touching) = (0, 0);
        for k in 0..4000 {
            // Around the aligned pose, the tip's end from 5 mm in front of the wall to past its
            // back: half the poses up to 0.3 mm off the axis, 0.7° of tilt and 2° of roll, half
            // within a tenth of that.
            let spread = if k % 2 == 0 { 1.0 } else { 0.1 };
            let mut off = || rng.random_range(-spread..spread);
            let (x, z, roll_off, tilt_x, tilt_z) =
                (off() * 0.3, off() * 0.3, off() * 0.035, off() * 0.012, off() * 0.012);
            let end = Vector::new(x, rng.random_range(-5.0..40.0), z);
            let roll = rng.random_range(0..6) as f32 * STAR_PITCH + roll_off;
            let tilt = Vector::new(tilt_x, 0.0, tilt_z);
            let pose = peg_pose(end, roll, tilt);
            let distance = query::distance(&pose, peg.as_ref(), &socket_pose, socket.as_ref()).unwrap().distance;
            if filter.clear(&pose, 0.0) {
                skipped += 1;
                assert!(distance > PREDICTION, "skipped at {distance} mm: end {end:?}, roll {roll}, tilt {tilt:?}");
            }
            touching += usize::from(distance <= PREDICTION);
        }
        println!("{skipped} of 4000 skipped, {touching} within the prediction");
        // Both kinds are well represented: the bound is not vacuous, nor the sample.
        assert!(skipped > 1000 && touching > 1000, "{skipped} skipped, {touching} within the prediction");
    }

    #[test]
    fn the_pair_is_skipped_with_the_tip_centred_in_the_hole_but_not_at_the_wall_nor_moving_past_its_room() {
        let filter = PegSocketFilter::new(RigidBodyHandle::invalid(), HOLE, PREDICTION);
        for depth in [-10.0, -0.1, 0.0, 10.0, 34.0] {
            for roll in [0.0, STAR_PITCH, -2.0 * STAR_PITCH] {
                let pose = peg_pose(Vector::new(0.0, depth, 0.0), roll, Vector::ZERO);
                assert!(filter.clear(&pose, 0.0), "not skipped at depth {depth} mm, roll {roll}");
            }
        }
        // Fully in, the handle meets the wall's face.
        assert!(!filter.clear(&peg_pose(Vector::new(0.0, 35.0, 0.0), 0.0, Vector::ZERO), 0.0));
        // 30° off (a wrong tip) in front of the hole: the tip's end face at the wall.
        assert!(!filter.clear(&peg_pose(Vector::new(0.0, 0.0, 0.0), STAR_PITCH / 2.0, Vector::ZERO), 0.0));
        assert!(filter.clear(&peg_pose(Vector::new(0.0, -1.0, 0.0), STAR_PITCH / 2.0, Vector::ZERO), 0.0));
        // Moving, the peg needs room for its travel in the step too.
        let centred = peg_pose(Vector::new(0.0, 10.0, 0.0), 0.0, Vector::ZERO);
        assert!(filter.clear(&centred, 0.05) && !filter.clear(&centred, 0.2));
        let in_front = peg_pose(Vector::new(0.0, -1.0, 0.0), STAR_PITCH / 2.0, Vector::ZERO);
        assert!(!filter.clear(&in_front, 0.5));
    }
}
