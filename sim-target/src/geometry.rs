//! Shapes of the cell's objects, in millimetres (the Rapier side of the boundary).
//!
//! The peg: a 20×20×80 mm cuboid handle and a 35 mm six-point star tip, coaxial, the
//! tip along the peg's +x axis, with a 1 mm chamfer at its end. Peg frame origin: the handle's
//! centre. A star point is aligned with the handle's ±y faces, so a peg lying on a ±z face has its
//! star in the "right" orientation and one lying on a ±y face is 30° off.
//!
//! The socket: a wall with a star hole whose axis is horizontal, offset outward by the clearance,
//! made of 6 convex prisms (one per valley of the star: the material between the rays through
//! the two points beside it, outside the star's two edges there, inside the wall's rectangle).
//! The material is convex at a valley, so 6 pieces suffice, and the tip has half the pairs to
//! test that one prism per star edge gave it.

use std::f32::consts::{FRAC_PI_3, FRAC_PI_6};

use rapier3d::math::{Pose, Vector};
use rapier3d::prelude::{MassProperties, SharedShape};

/// Handle half-extents, mm.
pub const HANDLE_HALF: [f32; 3] = [40.0, 10.0, 10.0];
/// Length of the star tip, mm.
pub const TIP_LENGTH: f32 = 35.0;
/// Radius of the star's points, mm.
pub const STAR_POINT_RADIUS: f32 = 8.0;
/// Radius of the star's valleys, mm.
pub const STAR_VALLEY_RADIUS: f32 = 5.0;
/// Chamfer at the tip's end, mm.
pub const TIP_CHAMFER: f32 = 1.0;
/// Where the tip's end face lies on the peg's x axis, mm.
pub const TIP_END_X: f32 = HANDLE_HALF[0] + TIP_LENGTH;
/// Radial clearance between the tip and the hole, mm.
pub const HOLE_CLEARANCE: f32 = 1.0;
/// Depth of the hole (thickness of the socket wall), mm.
pub const HOLE_DEPTH: f32 = 30.0;

/// A point of the star outline at `radius` and `angle` (from the +y axis towards +z), as (y, z).
fn star_vertex(radius: f32, angle: f32) -> (f32, f32) {
    (radius * angle.cos(), radius * angle.sin())
}

/// The star outline: 12 vertices alternating point (even index) and valley (odd), as (y, z).
pub fn star_outline(point_radius: f32, valley_radius: f32) -> [(f32, f32); 12] {
    std::array::from_fn(|i| {
        let radius = if i % 2 == 0 { point_radius } else { valley_radius };
        star_vertex(radius, i as f32 * FRAC_PI_6)
    })
}

/// The peg's collision shapes, as a compound: the handle and three convex hulls for the tip,
/// each a bar through two opposite star points and the four valleys beside them, with the
/// chamfer at its end. The bars overlap at the star's centre, so the peg's mass comes from
/// [`peg_pieces`] instead ([`peg_mass_properties`]). Three hulls, where a hexagonal core and six
/// point prisms (the pieces) are seven: fewer pairs against every shape the tip meets.
pub fn peg_shapes() -> Vec<(Pose, SharedShape)> {
    let outline = star_outline(STAR_POINT_RADIUS, STAR_VALLEY_RADIUS);
    let bars = (0..3).map(|k| [0, 1, 5, 6, 7, 11].map(|i| outline[(2 * k + i) % 12])).map(|bar| tip_prism(&bar));
    std::iter::once(peg_handle()).chain(bars).collect()
}

/// The peg cut into pieces that do not overlap: the handle, the tip's hexagonal core and its six
/// point prisms. The chamfered end of a point prism pulls its valley corners in too, so its hull
/// reaches a little into the core along the prism: about 0.4 g on the mass.
pub fn peg_pieces() -> Vec<(Pose, SharedShape)> {
    let outline = star_outline(STAR_POINT_RADIUS, STAR_VALLEY_RADIUS);
    let core: Vec<(f32, f32)> = outline.iter().skip(1).step_by(2).copied().collect();
    let points = (0..6).map(|k| tip_prism(&[outline[(2 * k + 11) % 12], outline[2 * k], outline[2 * k + 1]]));
    [peg_handle(), tip_prism(&core)].into_iter().chain(points).collect()
}

/// The peg's mass properties at `density` (mass per mm³), in the peg frame, from its pieces.
pub fn peg_mass_properties(density: f32) -> MassProperties {
    peg_pieces().iter().map(|(_, s)| s.mass_properties(density)).sum()
}

/// The peg's handle, a cuboid about the peg frame's origin.
fn peg_handle() -> (Pose, SharedShape) {
    (Pose::IDENTITY, SharedShape::cuboid(HANDLE_HALF[0], HANDLE_HALF[1], HANDLE_HALF[2]))
}

/// A cross-section `polygon` of the tip (as (y, z)), extruded from the handle's end face to the
/// chamfer, then shrunk radially by the chamfer to the tip's end face, as one convex hull.
fn tip_prism(polygon: &[(f32, f32)]) -> (Pose, SharedShape) {
    let (x0, x1, x2) = (HANDLE_HALF[0], TIP_END_X - TIP_CHAMFER, TIP_END_X);
    let shrink = |(y, z): (f32, f32)| {
        let r = (y * y + z * z).sqrt().max(1e-6);
        let k = ((r - TIP_CHAMFER) / r).max(0.0);
        (y * k, z * k)
    };
    let points: Vec<Vector> = polygon
        .iter()
        .flat_map(|&(y, z)| {
            let (ys, zs) = shrink((y, z));
            [Vector::new(x0, y, z), Vector::new(x1, y, z), Vector::new(x2, ys, zs)]
        })
        .collect();
    (Pose::IDENTITY, SharedShape::convex_hull(&points).expect("the tip's prisms are non-degenerate"))
}

/// The wall around the hole as 6 convex prisms, in the hole frame: hole axis along +y (depth
/// from 0 at the front face to `HOLE_DEPTH`), the star in the x–z plane with its points at
/// k·60° from +x towards +z, the wall spanning `x_range` × `z_range` around the hole centre.
pub fn socket_shapes(x_range: [f32; 2], z_range: [f32; 2]) -> Vec<(Pose, SharedShape)> {
    let outline = hole_outline();
    let rectangle =
        [(x_range[0], z_range[0]), (x_range[1], z_range[0]), (x_range[1], z_range[1]), (x_range[0], z_range[1])];
    let far = 1e4;
    let ray = |p: (f32, f32)| {
        let n = (p.0 * p.0 + p.1 * p.1).sqrt();
        (p.0 / n * far, p.1 / n * far)
    };
    (0..6)
        .map(|k| {
            let (a, valley, b) = (outline[2 * k], outline[2 * k + 1], outline[(2 * k + 2) % 12]);
            // Between the rays through the points a and b, clipped to the rectangle, minus the star.
            let piece = [a, ray(a), ray(b), b, valley];
            let polygon = clip_convex(&piece, &rectangle);
            let points: Vec<Vector> =
                polygon.iter().flat_map(|&(x, z)| [Vector::new(x, 0.0, z), Vector::new(x, HOLE_DEPTH, z)]).collect();
            (Pose::IDENTITY, SharedShape::convex_hull(&points).expect("wall prisms are non-degenerate"))
        })
        .collect()
}

/// Sutherland–Hodgman: the part of convex polygon `subject` inside convex polygon `clip` (both
/// counter-clockwise).
fn clip_convex(subject: &[(f32, f32)], clip: &[(f32, f32)]) -> Vec<(f32, f32)> {
    let mut out = subject.to_vec();
    for i in 0..clip.len() {
        let (a, b) = (clip[i], clip[(i + 1) % clip.len()]);
        let inside = |p: (f32, f32)| (b.0 - a.0) * (p.1 - a.1) - (b.1 - a.1) * (p.0 - a.0) >= 0.0;
        let cross = |p: (f32, f32), q: (f32, f32)| {
            let (dx, dy) = (q.0 - p.0, q.1 - p.1);
            let (ex, ey) = (b.0 - a.0, b.1 - a.1);
            let t = (ex * (a.1 - p.1) - ey * (a.0 - p.0)) / (ex * dy - ey * dx);
            (p.0 + t * dx, p.1 + t * dy)
        };
        let input = std::mem::take(&mut out);
        for j in 0..input.len() {
            let (p, q) = (input[j], input[(j + 1) % input.len()]);
            match (inside(p), inside(q)) {
                (true, true) => out.push(q),
                (true, false) => out.push(cross(p, q)),
                (false, true) => {
                    out.push(cross(p, q));
                    out.push(q);
                }
                (false, false) => {}
            }
        }
    }
    out
}

/// The hole's outline (clearance added) in the hole frame, as (x, z): points at even indices,
/// valleys at odd ones.
pub fn hole_outline() -> [(f32, f32); 12] {
    star_outline(STAR_POINT_RADIUS + HOLE_CLEARANCE, STAR_VALLEY_RADIUS + HOLE_CLEARANCE)
}

/// The least distance between the tip's star and the hole's walls, mm, with the tip on the
/// hole's axis and its points in the hole's points. It is measured square to the walls, so it
/// is less than the radial [`HOLE_CLEARANCE`].
pub fn aligned_tip_clearance() -> f32 {
    let tip = star_outline(STAR_POINT_RADIUS, STAR_VALLEY_RADIUS);
    let hole = hole_outline();
    // The outlines do not cross, so the least distance is from a vertex of one to an edge of
    // the other.
    let to_edges = |p: (f32, f32), outline: &[(f32, f32); 12]| {
        (0..12).map(|j| distance_to_segment(p, outline[j], outline[(j + 1) % 12])).fold(f32::INFINITY, f32::min)
    };
    let from_tip = tip.iter().map(|&p| to_edges(p, &hole));
    let from_hole = hole.iter().map(|&p| to_edges(p, &tip));
    from_tip.chain(from_hole).fold(f32::INFINITY, f32::min)
}

/// The distance from `p` to the segment `a`–`b`, in a plane.
fn distance_to_segment(p: (f32, f32), a: (f32, f32), b: (f32, f32)) -> f32 {
    let (dx, dz) = (b.0 - a.0, b.1 - a.1);
    let t = (((p.0 - a.0) * dx + (p.1 - a.1) * dz) / (dx * dx + dz * dz)).clamp(0.0, 1.0);
    (p.0 - a.0 - t * dx).hypot(p.1 - a.1 - t * dz)
}

/// The peg's centre of mass in the peg frame, mm: on the long axis, towards the tip.
pub fn peg_center_of_mass() -> f32 {
    peg_mass_properties(1.0).local_com.x
}

/// Angle between two neighbouring star points.
pub const STAR_PITCH: f32 = FRAC_PI_3;

#[cfg(test)]
mod tests {
    use super::*;
    use rapier3d::parry::query::PointQuery;
    use rapier3d::parry::shape::ConvexPolyhedron;

    #[test]
    fn clipping_a_wedge_to_a_square() {
        let square = [(-10.0, -10.0), (10.0, -10.0), (10.0, 10.0), (-10.0, 10.0)];
        let wedge = [(1.0, 0.0), (100.0, 0.0), (100.0, 100.0), (1.0, 1.0)];
        let p = clip_convex(&wedge, &square);
        let area: f32 =
            (0..p.len()).map(|i| p[i].0 * p[(i + 1) % p.len()].1 - p[(i + 1) % p.len()].0 * p[i].1).sum::<f32>() / 2.0;
        // The quadrilateral (1,0)-(10,0)-(10,10)-(1,1) by the shoelace formula.
        assert!((area - 49.5).abs() < 1e-3, "{area}");
        assert!(p.iter().all(|&(x, z)| x.abs() <= 10.0 + 1e-4 && z.abs() <= 10.0 + 1e-4));
    }

    #[test]
    fn socket_pieces_fill_the_wall_but_the_hole() {
        let pieces = socket_shapes([-70.0, 70.0], [-190.0, 70.0]);
        assert_eq!(pieces.len(), 6);
        let volume: f32 = pieces.iter().map(|(_, s)| s.mass_properties(1.0).mass()).sum();
        // The star: 12 triangles from the centre, each between a point and a valley 30° apart.
        let (point, valley) = (STAR_POINT_RADIUS + HOLE_CLEARANCE, STAR_VALLEY_RADIUS + HOLE_CLEARANCE);
        let star = 12.0 * 0.5 * point * valley * FRAC_PI_6.sin();
        let expected = (140.0 * 260.0 - star) * HOLE_DEPTH;
        assert!((volume - expected).abs() < expected * 1e-4, "{volume} mm³ vs {expected}");
        // The pieces meet only on their faces: the hole's centre and a point just inside a star
        // point are in none, a point just outside a valley is in one.
        let inside = |x: f32, z: f32| {
            pieces
                .iter()
                .filter(|(_, s)| s.as_convex_polyhedron().unwrap().contains_local_point(Vector::new(x, 15.0, z)))
                .count()
        };
        assert_eq!(inside(0.0, 0.0), 0);
        assert_eq!(inside(point - 0.1, 0.0), 0);
        let v = FRAC_PI_6;
        assert_eq!(inside((valley + 0.1) * v.cos(), (valley + 0.1) * v.sin()), 1);
    }

    #[test]
    fn the_aligned_tip_clears_the_walls_by_what_a_dense_sampling_finds() {
        let clearance = aligned_tip_clearance();
        // Every point of the tip's outline, 200 to an edge, against every edge of the hole's.
        let tip = star_outline(STAR_POINT_RADIUS, STAR_VALLEY_RADIUS);
        let hole = hole_outline();
        let sampled = (0..12)
            .flat_map(|i| {
                let (a, b) = (tip[i], tip[(i + 1) % 12]);
                (0..200).map(move |k| {
                    let t = k as f32 / 200.0;
                    (a.0 + t * (b.0 - a.0), a.1 + t * (b.1 - a.1))
                })
            })
            .map(|p| (0..12).map(|j| distance_to_segment(p, hole[j], hole[(j + 1) % 12])).fold(f32::INFINITY, f32::min))
            .fold(f32::INFINITY, f32::min);
        assert!(clearance <= sampled + 1e-5 && sampled - clearance < 1e-3, "{clearance} mm against {sampled} sampled");
        assert!(clearance > 0.6 && clearance < HOLE_CLEARANCE, "{clearance} mm");
    }

    #[test]
    fn the_tips_three_bars_cover_what_its_seven_pieces_do() {
        // Every point of a grid over the tip's box (past the handle's end face) lies in one of
        // the collision shapes exactly where it lies in one of the pieces the mass comes from.
        let inside = |shapes: &[(Pose, SharedShape)], p: Vector| {
            shapes.iter().any(|(pose, s)| s.as_shape::<ConvexPolyhedron>().is_some_and(|h| h.contains_point(pose, p)))
        };
        let (bars, pieces) = (peg_shapes(), peg_pieces());
        assert_eq!(bars.len(), 4, "the handle and three bars");
        let (mut solid, mut checked) = (0, 0);
        let r = STAR_POINT_RADIUS + 0.5;
        for i in 0..24 {
            for j in 0..41 {
                for k in 0..41 {
                    let x = HANDLE_HALF[0] + 0.1 + (TIP_LENGTH - 0.2) * i as f32 / 23.0;
                    let p = Vector::new(x, -r + 2.0 * r * j as f32 / 40.0, -r + 2.0 * r * k as f32 / 40.0);
                    let (a, b) = (inside(&bars, p), inside(&pieces, p));
                    assert_eq!(a, b, "at {p:?}: in a bar {a}, in a piece {b}");
                    solid += usize::from(a);
                    checked += 1;
                }
            }
        }
        // The star's section is about 120 mm² of the grid's 289 mm².
        assert!(solid > checked / 4 && solid < checked / 2, "{solid} of {checked} points inside");
    }

    #[test]
    fn peg_weighs_about_45_g() {
        // Handle 80×20×20 mm plus the star's 120 mm² over 35 mm, at 1250 kg/m³.
        let volume = peg_mass_properties(1.0).mass();
        let nominal = 80.0 * 20.0 * 20.0 + 120.0 * TIP_LENGTH;
        assert!(volume > nominal * 0.99 && volume < nominal * 1.02, "{volume} mm³ vs {nominal}");
        let grams = volume * 1250e-9 * 1000.0;
        assert!((44.0..47.0).contains(&grams), "{grams} g");
    }
}
