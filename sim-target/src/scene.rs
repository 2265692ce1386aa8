//! The cell for viewers: every part's collision shapes as one triangle mesh in the part's own
//! frame, and where the moving parts are given what the robot reports (joint angles, finger angle,
//! the tracked peg pose). The meshes come from the physics world itself, so a viewer shows exactly
//! the shapes that collide. SI units, world frame.

use nalgebra::{Isometry3, Translation3};
use rapier3d::math::{Pose, Vector};
use rapier3d::prelude::TypedShape;

use crate::arm::{ArmModel, JOINTS};
use crate::cell::Cell;
use crate::gripper::opening_of_angle;
use crate::world::{MM, gripper_geometry as g};

/// The fixed parts, told apart by the tag their colliders carry.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum Scenery {
    /// The table, top at z = 0.
    Table = 1,
    /// The basket's floor and its four slopes.
    Basket = 2,
    /// The wall with the star hole.
    Socket = 3,
}

impl Scenery {
    /// Every fixed part, in the order [`meshes`] lists them.
    pub const ALL: [Scenery; 3] = [Scenery::Table, Scenery::Basket, Scenery::Socket];
}

/// A rigid part of the cell.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Part {
    /// A fixed part.
    Scenery(Scenery),
    /// An arm link's body, by its index in [`ArmModel::links`]: a link moved by a joint (or the
    /// base), carrying the shapes of the fixed links after it.
    Link(usize),
    /// The gripper's palm, on the wrist sensor's frame.
    Palm,
    /// A finger: 0 on the palm's −y side, 1 on its +y side.
    Finger(usize),
    /// The peg.
    Peg,
}

/// One part's shapes as a triangle mesh.
#[derive(Debug, Clone, PartialEq)]
pub struct PartMesh {
    /// The part.
    pub part: Part,
    /// Vertices in the part's frame, m.
    pub vertices: Vec<[f32; 3]>,
    /// Triangles, as indices into `vertices`.
    pub triangles: Vec<[u32; 3]>,
}

/// Segments around the round shapes (the arm's spheres and cylinders).
const ROUND_SUBDIVISIONS: u32 = 16;

impl PartMesh {
    fn new(part: Part) -> Self {
        Self { part, vertices: Vec::new(), triangles: Vec::new() }
    }

    /// Appends a mesh given in millimetres in a frame at `pose` (mm) in the part's frame.
    fn append(&mut self, pose: &Pose, (vertices, triangles): (Vec<Vector>, Vec<[u32; 3]>)) {
        let base = self.vertices.len() as u32;
        self.vertices.extend(vertices.into_iter().map(|v| {
            let p = pose.transform_point(v);
            [p.x / MM as f32, p.y / MM as f32, p.z / MM as f32]
        }));
        self.triangles.extend(triangles.into_iter().map(|t| t.map(|i| i + base)));
    }

    /// Appends a collider's shape, recursing into compounds.
    fn append_shape(&mut self, pose: &Pose, shape: TypedShape<'_>) {
        match shape {
            TypedShape::Cuboid(s) => self.append(pose, s.to_trimesh()),
            TypedShape::Ball(s) => self.append(pose, s.to_trimesh(ROUND_SUBDIVISIONS, ROUND_SUBDIVISIONS)),
            TypedShape::Cylinder(s) => self.append(pose, s.to_trimesh(ROUND_SUBDIVISIONS)),
            TypedShape::ConvexPolyhedron(s) => self.append(pose, s.to_trimesh()),
            TypedShape::Compound(c) => {
                for (local, part) in c.shapes() {
                    self.append_shape(&(*pose * *local), part.as_typed_shape());
                }
            }
            // The cell is built from the shapes above only.
            _ => {}
        }
    }
}

/// Every part with shapes, in a fixed order: the scenery, the arm's bodies base first, the
/// palm, the fingers, the peg.
pub fn meshes(cell: &Cell) -> Vec<PartMesh> {
    let (world, bodies) = cell.physics();
    let mut parts: Vec<PartMesh> = Scenery::ALL.map(|s| PartMesh::new(Part::Scenery(s))).into();
    for (_, collider) in world.colliders.iter() {
        let tagged = Scenery::ALL.into_iter().position(|s| s as u128 == collider.user_data);
        if let Some(mesh) = tagged.map(|i| &mut parts[i]) {
            mesh.append_shape(collider.position(), collider.shape().as_typed_shape());
        }
    }
    let moving = bodies
        .links
        .iter()
        .map(|&(i, body)| (Part::Link(i), body))
        .chain([(Part::Palm, bodies.palm), (Part::Finger(0), bodies.fingers[0]), (Part::Finger(1), bodies.fingers[1])])
        .chain([(Part::Peg, bodies.peg)]);
    for (part, body) in moving {
        let mut mesh = PartMesh::new(part);
        for handle in world.bodies[body].colliders() {
            if let Some(collider) = world.colliders.get(*handle) {
                let local = collider.position_wrt_parent().copied().unwrap_or(Pose::IDENTITY);
                mesh.append_shape(&local, collider.shape().as_typed_shape());
            }
        }
        parts.push(mesh);
    }
    parts
}

/// Where the moving parts are, from what the robot reports: the links by forward kinematics of
/// the joint angles, the palm on the sensor frame, the fingers each half the opening the finger
/// angle gives (the drive centres a squeezed pair), the peg where the tracker saw it.
#[derive(Debug, Clone, PartialEq)]
pub struct PartPoses {
    links: Vec<Isometry3<f64>>,
    palm: Isometry3<f64>,
    fingers: [Isometry3<f64>; 2],
    peg: Isometry3<f64>,
}

impl PartPoses {
    /// The poses for joint angles `joints` (rad), finger angle `finger_angle` (rad, 0 = open;
    /// out of range, it is clamped to the stroke) and the peg at `peg`.
    pub fn new(model: &ArmModel, joints: &[f64; JOINTS], finger_angle: f64, peg: Isometry3<f64>) -> Self {
        let mut links = vec![Isometry3::identity(); model.links.len()];
        model.link_poses(joints, &mut links);
        let palm = links[model.sensor_link];
        // Each finger's prismatic coordinate: 0 open, −stroke/2 closed, along its side's y. A
        // reading that is not a number draws the fingers open.
        let stroke = f64::from(g::STROKE) / MM;
        let opening = opening_of_angle(finger_angle);
        let opening = if opening.is_finite() { opening.clamp(0.0, stroke) } else { stroke };
        let coordinate = -(stroke - opening) / 2.0;
        let fingers = [-1.0, 1.0].map(|side| palm * Translation3::new(0.0, side * coordinate, 0.0));
        Self { links, palm, fingers, peg }
    }

    /// The world pose of `part`'s frame (the identity for the scenery and for unknown links).
    pub fn of(&self, part: Part) -> Isometry3<f64> {
        match part {
            Part::Scenery(_) => Isometry3::identity(),
            Part::Link(i) => self.links.get(i).copied().unwrap_or_else(Isometry3::identity),
            Part::Palm => self.palm,
            Part::Finger(k) => self.fingers[k.min(1)],
            Part::Peg => self.peg,
        }
    }
}
