//! The Rapier boundary: building the physics world of the cell, in millimetres.
//!
//! Inside the world lengths are millimetres, masses kilograms, so forces are kg·mm/s² (mN) and
//! torques kg·mm²/s² (µN·m); everything outside this module and `gripper` is SI.

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};
use rapier3d::math::{Pose, Rotation, Vector};
use rapier3d::prelude::*;

use crate::arm::{ArmModel, Primitive};
use crate::config::CellConfig;
use crate::geometry;
use crate::pair_filters::PairFilters;
use crate::peg_socket::PegSocketFilter;
use crate::scene::Scenery;

/// Millimetres per metre.
pub(crate) const MM: f64 = 1000.0;

/// A world-frame vector into the simulation.
pub(crate) fn to_sim(v: &Vector3<f64>) -> Vector {
    Vector::new((v.x * MM) as f32, (v.y * MM) as f32, (v.z * MM) as f32)
}

/// A simulation vector out to the world frame, m.
pub(crate) fn to_si(v: Vector) -> Vector3<f64> {
    Vector3::new(f64::from(v.x), f64::from(v.y), f64::from(v.z)) / MM
}

/// A pose into the simulation.
pub(crate) fn to_sim_pose(p: &Isometry3<f64>) -> Pose {
    let q = p.rotation.quaternion();
    Pose::from_parts(
        to_sim(&p.translation.vector),
        Rotation::from_xyzw(q.i as f32, q.j as f32, q.k as f32, q.w as f32).normalize(),
    )
}

/// A simulation pose out to the world frame.
pub(crate) fn to_si_pose(p: &Pose) -> Isometry3<f64> {
    let r = p.rotation;
    Isometry3::from_parts(
        Translation3::from(to_si(p.translation)),
        UnitQuaternion::from_quaternion(Quaternion::new(
            f64::from(r.w),
            f64::from(r.x),
            f64::from(r.y),
            f64::from(r.z),
        )),
    )
}

/// Collision groups: the arm and the palm (rigid on the wrist) touch only the peg; the fingers
/// touch the peg and the fixed scenery; the peg touches everything.
mod groups {
    use rapier3d::prelude::{Group, InteractionGroups, InteractionTestMode};

    const STATIC: Group = Group::GROUP_1;
    const ARM: Group = Group::GROUP_2;
    const GRIPPER: Group = Group::GROUP_3;
    const PEG: Group = Group::GROUP_4;

    pub const SCENERY: InteractionGroups = InteractionGroups::new(STATIC, PEG.union(GRIPPER), InteractionTestMode::And);
    pub const ARM_LINKS: InteractionGroups = InteractionGroups::new(ARM, PEG, InteractionTestMode::And);
    pub const FINGERS: InteractionGroups = InteractionGroups::new(GRIPPER, PEG.union(STATIC), InteractionTestMode::And);
    pub const PEG_BODY: InteractionGroups = InteractionGroups::new(PEG, Group::ALL, InteractionTestMode::And);
}

/// The 2F-85's simplified geometry in the sensor frame (z along the approach), mm.
pub(crate) mod gripper_geometry {
    /// Full stroke: the largest opening between the pads.
    pub const STROKE: f32 = 85.0;
    /// Pad thickness.
    pub const PAD_THICKNESS: f32 = 8.0;
    /// Half-width of a pad along the sensor's x axis.
    pub const PAD_HALF_WIDTH: f32 = 11.0;
    /// The pinch point's distance from the sensor frame along z.
    pub const PINCH_Z: f32 = 155.8;
    /// Half-length of the pads along z around the pinch point.
    pub const PAD_HALF_LENGTH: f32 = 18.75;
    /// Where the fingers start along z (below the palm).
    pub const FINGER_TOP_Z: f32 = 105.0;
    /// Palm box: half-extents and centre along z.
    pub const PALM_HALF: [f32; 3] = [30.0, 45.0, 47.5];
    /// Centre of the palm box along z.
    pub const PALM_CENTRE_Z: f32 = 58.3;
    /// Mass of the whole 2F-85, kg (datasheet); the palm gets what the fingers leave.
    pub const GRIPPER_MASS: f32 = 0.925;
    /// A finger's travel on its joint: from open (0) to closed (half the stroke inwards).
    pub const FINGER_RANGE: [f32; 2] = [-STROKE / 2.0, 0.0];
}

/// Precomputed shapes, shared by every world the cell builds.
pub(crate) struct Shapes {
    peg: SharedShape,
    socket: SharedShape,
}

impl Shapes {
    pub(crate) fn new() -> Self {
        let socket = geometry::socket_shapes([-70.0, 70.0], [-190.0, 70.0]);
        Self { peg: SharedShape::compound(geometry::peg_shapes()), socket: SharedShape::compound(socket) }
    }
}

/// Handles of the bodies the cell drives and reads.
pub(crate) struct Bodies {
    /// The arm's bodies, the base's (fixed) and one kinematic body per moving link: the index of
    /// the link each one follows, and its handle. A moving link's body is out of the world
    /// while the link is far from the peg ([`rest_far_links`]).
    pub links: Vec<(usize, RigidBodyHandle)>,
    /// The gripper's palm: kinematic, following the sensor frame (the wrist link's pose at the
    /// sensor), so the wrist's load is the tool's momentum and contacts (`crate::wrench`).
    pub palm: RigidBodyHandle,
    /// The fingers: [0] mirrors [1], which is force-limited.
    pub fingers: [RigidBodyHandle; 2],
    /// Joints palm → finger: each holds its finger on its axis and drives it along it; the
    /// finger's rotation follows the palm's ([`steer_fingers`]), not the joint.
    pub finger_joints: [ImpulseJointHandle; 2],
    /// The peg.
    pub peg: RigidBodyHandle,
}

impl Bodies {
    /// The tool past the wrist sensor: the palm, then the two fingers.
    pub fn tool(&self) -> [RigidBodyHandle; 3] {
        [self.palm, self.fingers[0], self.fingers[1]]
    }
}

/// Turns the fingers with the palm over the next step of `dt` seconds: each finger's angular
/// velocity takes it from where it is to `palm_next`, the palm's rotation at the step's end.
/// The fingers' rotations are locked against the solver, so contacts leave that velocity as it
/// is and the tool turns as one rigid piece, as the real gripper's linkage holds it. (Before
/// 2026-12-24 three of each prismatic joint's rows held the rotation, rebuilt and solved in
/// every substep: a tenth of a tick.)
pub(crate) fn steer_fingers(world: &mut PhysicsWorld, bodies: &Bodies, palm_next: Rotation, dt: f64) {
    for finger in bodies.fingers {
        let body = &mut world.bodies[finger];
        let turn = palm_next * body.rotation().inverse();
        // The short way round: a quaternion and its negative are the same rotation.
        let turn = if turn.w < 0.0 { -turn } else { turn }.to_scaled_axis();
        body.set_angvel(turn / dt as f32, true);
    }
}

/// How far apart the bounding boxes of an arm link and of the peg must be for the link to rest
/// out of the world, mm: far more than a link can travel in a 1 ms step (under 20 mm with every
/// joint at its speed limit). A coarse step is longer, and checks the resting links' reach
/// itself (`Cell::can_step_coarse`).
pub(crate) const LINK_REST_DISTANCE: f32 = 150.0;

/// Takes out of the world each moving arm link that is far from the peg, and brings back each
/// one that has come near, at `link_poses` (the links' poses now). The links touch only the
/// peg, so one far from it takes no part in a step; resting, it costs the step nothing, where
/// each kinematic body in the world otherwise costs about 2 % of a scripted episode's
/// instructions (its velocity from its poses, its slot in the solver, its bounding box).
pub(crate) fn rest_far_links(world: &mut PhysicsWorld, bodies: &Bodies, link_poses: &[Isometry3<f64>]) {
    let Some(peg) = peg_box(world, bodies) else { return };
    for &(link, handle) in &bodies.links {
        // Only a body that changes is borrowed mutably: that marks it as changed for the step.
        let body = &world.bodies[handle];
        if body.is_fixed() {
            continue;
        }
        let enabled = body.is_enabled();
        let pose = to_sim_pose(&link_poses[link]);
        let near = boxes_at(world, handle, pose).any(|b| b.loosened(LINK_REST_DISTANCE).intersects(&peg));
        if near != enabled {
            let body = &mut world.bodies[handle];
            if near {
                body.set_position(pose, true);
            }
            body.set_enabled(near);
        }
    }
}

/// The peg's bounding box, world, mm.
pub(crate) fn peg_box(world: &PhysicsWorld, bodies: &Bodies) -> Option<Aabb> {
    let colliders = world.bodies[bodies.peg].colliders().iter().filter_map(|c| world.colliders.get(*c));
    colliders.map(|c| c.compute_aabb()).reduce(|a, b| a.merged(&b))
}

/// The bounding boxes of `body`'s colliders with the body at `pose`, world, mm (where it is in
/// the world or not).
pub(crate) fn boxes_at(world: &PhysicsWorld, body: RigidBodyHandle, pose: Pose) -> impl Iterator<Item = Aabb> + '_ {
    world.bodies[body].colliders().iter().filter_map(|c| world.colliders.get(*c)).map(move |c| {
        let local = c.position_wrt_parent().copied().unwrap_or(Pose::IDENTITY);
        c.shape().compute_aabb(&(pose * local))
    })
}

fn integration_parameters(config: &CellConfig) -> IntegrationParameters {
    let p = &config.physics;
    IntegrationParameters {
        dt: p.dt as f32,
        length_unit: MM as f32,
        num_solver_iterations: p.solver_iterations as usize,
        contact_softness: SpringCoefficients::new(p.contact_frequency as f32, 10.0),
        static_contact_softness: SpringCoefficients::new(p.static_contact_frequency as f32, 10.0),
        normalized_prediction_distance: p.prediction_distance as f32,
        // Stale recycled contacts give phantom kN forces during insertion (measured on rapier3d 0.36).
        contact_recycling: false,
        // Friction in both passes: otherwise a held peg creeps out of the grasp (~0.2 mm/s).
        friction_in_bias_pass: true,
        // Per-point friction: the simplified model lets a held peg pitch about the pads' axis.
        friction_model: FrictionModel::Coulomb,
        ..IntegrationParameters::default()
    }
}

/// A URDF collision primitive as a shape in its body's frame.
fn primitive_shape(pose: &Isometry3<f64>, primitive: Primitive) -> (Pose, SharedShape) {
    let local = to_sim_pose(pose);
    match primitive {
        Primitive::Sphere { radius } => (local, SharedShape::ball((radius * MM) as f32)),
        // Rapier's cylinders run along y, URDF's along z.
        Primitive::Cylinder { radius, length } => (
            local * Pose::from_rotation(Rotation::from_rotation_x(std::f32::consts::FRAC_PI_2)),
            SharedShape::cylinder((length * MM / 2.0) as f32, (radius * MM) as f32),
        ),
    }
}

/// Builds the whole cell: scenery, arm at `link_poses`, gripper open, peg at `peg_pose`; with
/// the physics hook its steps need.
pub(crate) fn build(
    config: &CellConfig,
    model: &ArmModel,
    shapes: &Shapes,
    link_poses: &[Isometry3<f64>],
    peg_pose: &Isometry3<f64>,
) -> (PhysicsWorld, Bodies, PairFilters) {
    let mut w = PhysicsWorld::new();
    w.gravity = Vector::new(0.0, 0.0, -9810.0);
    w.integration_parameters = integration_parameters(config);
    let layout = &config.layout;

    // Table (top at z = 0), basket floor and slopes, socket; each tagged with its part for viewers.
    let scenery = w.insert_body(RigidBodyBuilder::fixed());
    let fixed =
        |b: ColliderBuilder, part: Scenery| b.collision_groups(groups::SCENERY).friction(0.6).user_data(part as u128);
    w.insert_collider(
        fixed(ColliderBuilder::cuboid(1500.0, 1500.0, 50.0).translation(Vector::new(0.0, 0.0, -50.0)), Scenery::Table),
        Some(scenery),
    );
    let floor = to_sim(&Vector3::from(layout.basket_floor));
    let half = (layout.basket_half_size * MM) as f32;
    w.insert_collider(
        fixed(
            ColliderBuilder::cuboid(half, half, floor.z / 2.0).translation(Vector::new(
                floor.x,
                floor.y,
                floor.z / 2.0,
            )),
            Scenery::Basket,
        ),
        Some(scenery),
    );
    let rise = (layout.slope_height * MM) as f32;
    let thickness = 10.0;
    let slope_half_len = rise * std::f32::consts::SQRT_2 / 2.0;
    for k in 0..4 {
        // A plate whose top face rises at 45° from the floor's edge, outwards.
        let yaw = k as f32 * std::f32::consts::FRAC_PI_2;
        let out = Vector::new(yaw.cos(), yaw.sin(), 0.0);
        let tilt = Rotation::from_axis_angle(Vector::new(-yaw.sin(), yaw.cos(), 0.0), -std::f32::consts::FRAC_PI_4);
        let along = tilt * out;
        let normal = tilt * Vector::Z;
        let centre = floor + out * half + along * slope_half_len - normal * (thickness / 2.0);
        let rotation = tilt * Rotation::from_rotation_z(yaw);
        w.insert_collider(
            fixed(
                ColliderBuilder::cuboid(slope_half_len, half + rise + thickness, thickness / 2.0)
                    .position(Pose::from_parts(centre, rotation)),
                Scenery::Basket,
            ),
            Some(scenery),
        );
    }
    let hole = to_sim(&Vector3::from(layout.hole_entrance));
    // The socket's pairs go through the peg–socket filter (`PegSocketFilter`).
    let socket = w.insert_collider(
        fixed(ColliderBuilder::new(shapes.socket.clone()).translation(hole), Scenery::Socket)
            .active_hooks(ActiveHooks::FILTER_CONTACT_PAIRS),
        Some(scenery),
    );

    // Arm links: one kinematic body per moving link (and the base), carrying its fixed children
    // up to the sensor; the gripper past the sensor is built below.
    // Each body's primitives go in one compound: its bounding box then follows the body with one
    // transform a step, where a cylinder of its own needs six support-point queries.
    let mut link_bodies = Vec::new();
    let mut link_shapes: Vec<Vec<(Pose, SharedShape)>> = Vec::new();
    let mut carrier = 0;
    for (i, link) in model.links.iter().enumerate().take(model.sensor_link + 1) {
        if i == 0 || link.joint.is_some() {
            carrier = i;
            // The base never moves: fixed, it costs nothing in a step.
            let builder = if i == 0 { RigidBodyBuilder::fixed() } else { RigidBodyBuilder::kinematic_position_based() };
            let body = w.insert_body(builder.pose(to_sim_pose(&link_poses[i])));
            link_bodies.push((i, body));
            link_shapes.push(Vec::new());
        }
        let relative = link_poses[carrier].inverse() * link_poses[i];
        let shapes = link_shapes.last_mut().expect("the base link has a body");
        shapes.extend(link.collisions.iter().map(|(pose, primitive)| primitive_shape(&(relative * pose), *primitive)));
    }
    for (&(_, body), shapes) in link_bodies.iter().zip(link_shapes) {
        if !shapes.is_empty() {
            let compound = ColliderBuilder::new(SharedShape::compound(shapes)).collision_groups(groups::ARM_LINKS);
            w.insert_collider(compound, Some(body));
        }
    }

    // Gripper: the palm rigid on the wrist (its own kinematic body at the sensor frame, so the
    // fingers' joints and the load's reference frame are the palm's), two fingers sliding on
    // joints to it. Like the arm's links, the palm touches only the peg: the fingers reach
    // below it.
    use gripper_geometry as g;
    let sensor = to_sim_pose(&link_poses[model.sensor_link]);
    let palm_volume = 8.0 * g::PALM_HALF[0] * g::PALM_HALF[1] * g::PALM_HALF[2];
    let palm = w
        .insert(
            RigidBodyBuilder::kinematic_position_based().pose(sensor),
            ColliderBuilder::cuboid(g::PALM_HALF[0], g::PALM_HALF[1], g::PALM_HALF[2])
                .translation(Vector::new(0.0, 0.0, g::PALM_CENTRE_Z))
                .density((g::GRIPPER_MASS - 2.0 * config.gripper.finger_mass as f32) / palm_volume)
                .collision_groups(groups::ARM_LINKS),
        )
        .0;
    let finger_half_len = (g::PINCH_Z + g::PAD_HALF_LENGTH - g::FINGER_TOP_Z) / 2.0;
    let finger_centre_z = g::FINGER_TOP_Z + finger_half_len;
    let mut fingers = [palm; 2];
    let mut finger_joints = [ImpulseJointHandle::invalid(); 2];
    for (i, side) in [-1.0f32, 1.0].into_iter().enumerate() {
        let y = side * (g::STROKE / 2.0 + g::PAD_THICKNESS / 2.0);
        // The fingers turn with the palm (`steer_fingers`), so each joint holds only the two
        // sideways axes.
        let finger = w
            .insert(
                RigidBodyBuilder::dynamic().pose(sensor).lock_rotations().gyroscopic_forces_enabled(false),
                ColliderBuilder::cuboid(g::PAD_HALF_WIDTH, g::PAD_THICKNESS / 2.0, finger_half_len)
                    .translation(Vector::new(0.0, y, finger_centre_z))
                    .mass(config.gripper.finger_mass as f32)
                    .friction(config.gripper.pad_friction as f32)
                    .collision_groups(groups::FINGERS)
                    // Its pairs with the scenery's boxes go through `PairFilters`.
                    .active_hooks(ActiveHooks::FILTER_CONTACT_PAIRS),
            )
            .0;
        // Coordinate 0 = open; closing moves each finger inwards by up to half the stroke.
        let axis = Vector::new(0.0, side, 0.0);
        let joint = GenericJointBuilder::new(JointAxesMask::LIN_Y | JointAxesMask::LIN_Z)
            .local_axis1(axis)
            .local_axis2(axis)
            .limits(JointAxis::LinX, g::FINGER_RANGE)
            .build();
        finger_joints[i] = w.insert_impulse_joint(palm, finger, joint);
        fingers[i] = finger;
    }

    let peg_config = &config.peg;
    let peg = w
        .insert(
            RigidBodyBuilder::dynamic().pose(to_sim_pose(peg_pose)).ccd_enabled(true),
            ColliderBuilder::new(shapes.peg.clone())
                .mass_properties(geometry::peg_mass_properties((peg_config.density / MM.powi(3)) as f32))
                .friction(peg_config.friction as f32)
                .restitution(peg_config.restitution as f32)
                .collision_groups(groups::PEG_BODY),
        )
        .0;
    let prediction = w.integration_parameters.prediction_distance();
    let filters = PairFilters::new(PegSocketFilter::new(peg, hole, prediction), socket, prediction);
    (w, Bodies { links: link_bodies, palm, fingers, finger_joints, peg }, filters)
}
