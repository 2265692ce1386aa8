//! The cell: reset, commands, stepping and state, in SI units and the world frame.

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use protocol::can::CommandMode;
use protocol::link::OrientationRequest;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier3d::parry::query;
use rapier3d::prelude::{BoundingVolume, PhysicsWorld};

use crate::Error;
use crate::arm::{ArmModel, JOINTS, JointDrives, JointSprings};
use crate::config::{CellConfig, SENSOR_PERIOD};
use crate::geometry;
use crate::gripper::{GripperCommand, GripperDrive, GripperReading};
use crate::pair_filters::PairFilters;
use crate::scene::Part;
use crate::world::{self, Bodies, MM, Shapes, to_si_pose, to_sim_pose};
use crate::wrench;

/// How to reset the cell.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ResetOptions {
    /// Which tip orientation the random drop must give.
    pub orientation: OrientationRequest,
    /// Place the peg exactly here instead (overrides the random placement and `orientation`).
    pub peg_pose: Option<Isometry3<f64>>,
    /// Start the arm here instead of the configured start posture.
    pub arm_posture: Option<[f64; JOINTS]>,
}

/// Commands for the arm and the gripper, as the drives receive them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CellCommand {
    /// Joint velocities, rad/s.
    pub joint_velocity: [f64; JOINTS],
    /// Track or hold.
    pub joint_mode: CommandMode,
    /// The gripper's command.
    pub gripper: GripperCommand,
}

impl CellCommand {
    /// Everything still, at the given grip force.
    pub fn hold(grip_force: f64) -> Self {
        Self {
            joint_velocity: [0.0; JOINTS],
            joint_mode: CommandMode::Hold,
            gripper: GripperCommand { velocity: 0.0, force_limit: grip_force, mode: CommandMode::Hold },
        }
    }
}

/// A wrench in the sensor frame: force the tool exerts on the sensor (N), and torque about the
/// sensor frame's origin (N·m). Zeroed at reset with the gripper in free air, as a real sensor is.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Wrench {
    /// Force, N.
    pub force: [f64; 3],
    /// Torque, N·m.
    pub torque: [f64; 3],
}

/// One joint's reading.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct JointReading {
    /// Angle, rad.
    pub position: f64,
    /// Velocity, rad/s.
    pub velocity: f64,
    /// Torque that holds the arm against gravity and the wrist load, N·m.
    pub torque: f64,
    /// The joint sits at a position limit.
    pub at_limit: bool,
}

/// Everything the bus nodes report.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CellState {
    /// Simulated time since reset, s.
    pub time: f64,
    /// The joints.
    pub joints: [JointReading; JOINTS],
    /// The gripper.
    pub gripper: GripperReading,
    /// The wrist sensor.
    pub wrench: Wrench,
    /// Pose of the peg (handle centre), world frame.
    pub peg: Isometry3<f64>,
}

/// Datasheet noise of the FT300 (facts file): force N, torque N·m, one σ per axis.
const FORCE_NOISE: [f64; 3] = [1.2, 1.2, 0.5];
const TORQUE_NOISE: [f64; 3] = [0.02, 0.02, 0.12];

/// The clearance a coarse step keeps beyond what the moving colliders can travel in it, mm
/// (inside the world).
const COARSE_CLEARANCE: f32 = 5.0;

/// The simulated robot cell.
pub struct Cell {
    config: CellConfig,
    model: ArmModel,
    shapes: Shapes,
    world: PhysicsWorld,
    bodies: Bodies,
    /// Skips the pairs that cannot touch in a step (the peg and the socket, a finger and the
    /// scenery).
    pair_filters: PairFilters,
    drives: JointDrives,
    /// The joints' deflections, when the arm is compliant; none while a reset settles.
    springs: Option<JointSprings>,
    gripper: GripperDrive,
    link_poses: Vec<Isometry3<f64>>,
    /// Raw wrist load (sensor frame, SI) summed over the current sensor window, and its count.
    window: ([f64; 6], u32),
    /// Physics steps per sensor sample.
    sensor_window: u32,
    /// The latest raw sensor sample (sensor frame, SI).
    raw: [f64; 6],
    /// The last physics step's wrist load, before the sensor's averaging (sensor frame, SI).
    step_load: [f64; 6],
    tare: [f64; 6],
    noise: ChaCha8Rng,
    time: f64,
    /// Coarse steps taken since the reset.
    coarse_steps: u64,
}

impl Cell {
    /// A cell reset with seed 0.
    pub fn new(config: CellConfig) -> Result<Self, Error> {
        config.validate()?;
        let model = ArmModel::sawyer_2f85()?;
        let shapes = Shapes::new();
        let mut link_poses = vec![Isometry3::identity(); model.links.len()];
        let posture = config.arm.start_posture;
        model.link_poses(&posture, &mut link_poses);
        let (world, bodies, pair_filters) = world::build(&config, &model, &shapes, &link_poses, &Isometry3::identity());
        let drives = JointDrives::new(model.limits, posture, config.arm.max_acceleration);
        let gripper = GripperDrive::new(&config.gripper);
        let sensor_window = ((SENSOR_PERIOD / config.physics.dt).round() as u32).max(1);
        let mut cell = Self {
            config,
            model,
            shapes,
            world,
            bodies,
            pair_filters,
            drives,
            springs: None,
            gripper,
            link_poses,
            window: ([0.0; 6], 0),
            sensor_window,
            raw: [0.0; 6],
            step_load: [0.0; 6],
            tare: [0.0; 6],
            noise: ChaCha8Rng::seed_from_u64(0),
            time: 0.0,
            coarse_steps: 0,
        };
        cell.reset(0, &ResetOptions::default());
        Ok(cell)
    }

    /// The configuration.
    pub fn config(&self) -> &CellConfig {
        &self.config
    }

    /// The arm's model.
    pub fn arm_model(&self) -> &ArmModel {
        &self.model
    }

    /// Rebuilds the cell from scratch: the arm at its start posture at rest, the gripper open and
    /// the peg lying on the basket floor at a random position and yaw on a random face (so both
    /// tip orientations are equally likely), all determined by `seed`. The same seed and options
    /// always give the same cell, bit for bit.
    pub fn reset(&mut self, seed: u64, options: &ResetOptions) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let peg = options.peg_pose.unwrap_or_else(|| self.random_peg_pose(&mut rng, options.orientation));
        let posture = options.arm_posture.unwrap_or(self.config.arm.start_posture);
        self.model.link_poses(&posture, &mut self.link_poses);
        (self.world, self.bodies, self.pair_filters) =
            world::build(&self.config, &self.model, &self.shapes, &self.link_poses, &peg);
        self.drives = JointDrives::new(self.model.limits, posture, self.config.arm.max_acceleration);
        self.springs = None;
        self.gripper = GripperDrive::new(&self.config.gripper);
        self.noise = ChaCha8Rng::seed_from_u64(rng.random());
        self.tare = [0.0; 6];
        self.raw = [0.0; 6];
        self.window = ([0.0; 6], 0);
        // Let contacts settle for one sensor window, then zero the wrist sensor with the average
        // of the next, the gripper in free air.
        for _ in 0..2 * self.sensor_window {
            self.physics_step();
        }
        self.tare = self.raw;
        // The springs start with the tared sensor: the tool's weight is the servos' to carry.
        self.springs = self.config.arm.compliance.clone().map(JointSprings::new);
        self.time = 0.0;
        self.coarse_steps = 0;
    }

    /// A peg pose on the floor: yaw uniform, face chosen by `orientation`, position uniform
    /// where the whole peg lies on the flat floor with a 15 mm margin (room for the fingers).
    fn random_peg_pose(&self, rng: &mut ChaCha8Rng, orientation: OrientationRequest) -> Isometry3<f64> {
        let face: u8 = match orientation {
            OrientationRequest::Random => rng.random_range(0..4),
            OrientationRequest::Right => 2 * rng.random_range(0..2),
            OrientationRequest::Wrong => 2 * rng.random_range(0..2) + 1,
        };
        let yaw = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), rng.random_range(0.0..std::f64::consts::TAU));
        let rotation =
            yaw * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), f64::from(face) * std::f64::consts::FRAC_PI_2);
        let floor = Vector3::from(self.config.layout.basket_floor);
        let limit = self.config.layout.basket_half_size - 0.015;
        let half_width = f64::from(geometry::HANDLE_HALF[1]) / MM;
        let ends = [f64::from(geometry::TIP_END_X) / MM, -f64::from(geometry::HANDLE_HALF[0]) / MM];
        loop {
            let offset = Vector3::new(rng.random_range(-limit..limit), rng.random_range(-limit..limit), 0.0);
            let fits = ends.iter().all(|&x| {
                [-half_width, half_width].iter().all(|&y| {
                    // The handle's cross-section is square: the footprint depends on the yaw only.
                    let p = offset + yaw * Vector3::new(x, y, 0.0);
                    p.x.abs() <= limit && p.y.abs() <= limit
                })
            });
            if fits {
                let z = f64::from(geometry::HANDLE_HALF[2]) / MM + 1e-4;
                return Isometry3::from_parts(Translation3::from(floor + offset + Vector3::new(0.0, 0.0, z)), rotation);
            }
        }
    }

    /// Takes new commands; the drives follow them from the next physics step.
    pub fn apply(&mut self, command: &CellCommand) {
        self.drives.command = command.joint_velocity;
        self.drives.mode = command.joint_mode;
        self.gripper.command = command.gripper;
    }

    /// Advances one control tick (`steps_per_tick` physics steps). In free motion a whole sensor
    /// period may go as one step (see [`PhysicsConfig::coarse_free_motion`]).
    ///
    /// [`PhysicsConfig::coarse_free_motion`]: crate::config::PhysicsConfig::coarse_free_motion
    pub fn step_tick(&mut self) {
        let mut left = self.config.physics.steps_per_tick;
        while left > 0 {
            // A whole sensor period, from its start.
            let period = self.sensor_window;
            // The compliant arm's springs need the wrist's load every step.
            let coarse = self.config.physics.coarse_free_motion
                && self.config.arm.compliance.is_none()
                && period > 1
                && left >= period
                && self.window.1 == 0
                && self.can_step_coarse(period);
            let steps = if coarse { period } else { 1 };
            self.coarse_steps += u64::from(coarse);
            self.advance(steps);
            left -= steps;
        }
    }

    /// Coarse steps (whole sensor periods in one step, in free motion) taken since the reset.
    pub fn coarse_steps(&self) -> u64 {
        self.coarse_steps
    }

    /// Advances one physics step.
    pub fn physics_step(&mut self) {
        self.advance(1);
    }

    /// Advances `steps` physics steps in one step of the physics world; the joints' drives and
    /// springs still integrate at the configured step.
    fn advance(&mut self, steps: u32) {
        let base = self.config.physics.dt;
        let dt = base * f64::from(steps);
        for _ in 0..steps {
            self.drives.step(base);
        }
        // Which links take part in this step, from where they are at its start.
        world::rest_far_links(&mut self.world, &self.bodies, &self.link_poses);
        let q = self.joint_positions();
        self.model.link_poses(&q, &mut self.link_poses);
        for &(link, body) in &self.bodies.links {
            // Looked at through a shared reference: a body borrowed mutably is marked as
            // changed, and each step then goes over it again.
            let b = &self.world.bodies[body];
            if b.is_enabled() && b.is_kinematic() {
                self.world.bodies[body].set_next_kinematic_position(to_sim_pose(&self.link_poses[link]));
            }
        }
        // The palm is rigid on the wrist, at the sensor frame.
        let sensor = to_sim_pose(&self.link_poses[self.model.sensor_link]);
        self.world.bodies[self.bodies.palm].set_next_kinematic_position(sensor);
        let before = wrench::tool_velocities(&self.world, &self.bodies);
        // After `before`: the fingers' change of turn rate is this step's, as the palm's is.
        world::steer_fingers(&mut self.world, &self.bodies, sensor.rotation, dt);
        let touching = self.gripper_touching();
        self.gripper.drive(&mut self.world, &self.bodies, dt, touching);
        let physics = &self.config.physics;
        let iterations = if steps > 1 {
            // Substeps no longer than configured (the margin keeps 10 ms / 1 ms at 10).
            (dt / physics.coarse_substep - 1e-9).ceil().max(1.0) as u32
        } else if touching || self.peg_moving() {
            physics.solver_iterations
        } else {
            physics.idle_solver_iterations
        };
        self.world.integration_parameters.dt = dt as f32;
        self.world.integration_parameters.num_solver_iterations = iterations as usize;
        self.pair_filters.set_step(dt);
        self.world.step_with_events(&self.pair_filters, &());
        let substeps = f64::from(iterations);
        self.gripper.measure(&self.world, &self.bodies, dt, substeps);
        let load = wrench::wrist_load(&self.world, &self.bodies, &before, dt);
        self.sample_wrist(load, steps);
        for _ in 0..steps {
            self.deflect(base);
            self.time += base;
        }
    }

    /// Whether the next `steps` physics steps can go as one: the joints keep their velocities
    /// (an acceleration inside one step would be missed by the wrist sensor, which reads the
    /// last substep), the fingers are still, nothing interacts now, and every collider on the arm
    /// and the gripper stays farther from anything it can touch than twice the distance its
    /// fastest point travels in that time plus [`COARSE_CLEARANCE`], the links out of the world
    /// too ([`Cell::resting_links_stay_clear`]).
    fn can_step_coarse(&self, steps: u32) -> bool {
        let duration = self.config.physics.dt * f64::from(steps);
        if !self.drives.steady_for(duration) || !self.gripper.at_rest() || self.interacting() {
            return false;
        }
        let horizon = duration as f32;
        let w = &self.world;
        let driven =
            self.bodies.links.iter().map(|&(_, body)| body).chain([self.bodies.palm]).chain(self.bodies.fingers);
        let in_world = driven.filter(|&body| w.bodies[body].is_enabled());
        let in_world_clear = in_world.flat_map(|body| w.bodies[body].colliders()).all(|&handle| {
            let Some(collider) = w.colliders.get(handle) else { return true };
            let Some(body) = collider.parent().and_then(|b| w.bodies.get(b)) else { return true };
            let aabb = collider.compute_aabb();
            let com = body.center_of_mass();
            let reach = aabb.vertices().iter().map(|v| (*v - com).length()).fold(0.0, f32::max);
            let speed = body.linvel().length() + body.angvel().length() * reach;
            let margin = 2.0 * speed * horizon + COARSE_CLEARANCE;
            let grown = aabb.loosened(margin);
            w.colliders.iter().all(|(_, other)| {
                other.parent() == collider.parent()
                    || !collider.collision_groups().test(other.collision_groups())
                    || !grown.intersects(&other.compute_aabb())
                    || query::distance(collider.position(), collider.shape(), other.position(), other.shape())
                        .is_ok_and(|d| d.distance > margin)
            })
        });
        in_world_clear && self.resting_links_stay_clear(horizon)
    }

    /// Whether every link out of the world ([`world::rest_far_links`]) stays clear of the peg
    /// over the next `horizon` seconds, by the margin of [`Cell::can_step_coarse`]: its bounding
    /// boxes where the arm puts it, grown by twice the farthest their corners can travel at the
    /// joints' speeds now plus [`COARSE_CLEARANCE`], miss the peg's. (The links touch nothing
    /// but the peg.)
    fn resting_links_stay_clear(&self, horizon: f32) -> bool {
        let w = &self.world;
        let Some(peg) = world::peg_box(w, &self.bodies) else { return true };
        let mut resting = self.bodies.links.iter().filter(|&&(_, body)| !w.bodies[body].is_enabled());
        resting.all(|&(link, body)| {
            world::boxes_at(w, body, to_sim_pose(&self.link_poses[link])).all(|aabb| {
                // Joint j turns everything past it about an axis through link j + 1's origin.
                let speed: f32 = (0..link)
                    .map(|j| {
                        let pivot = world::to_sim(&self.link_poses[j + 1].translation.vector);
                        let lever = aabb.vertices().iter().map(|v| (*v - pivot).length()).fold(0.0, f32::max);
                        self.drives.velocity[j].abs() as f32 * lever
                    })
                    .sum();
                !aabb.loosened(2.0 * speed * horizon + COARSE_CLEARANCE).intersects(&peg)
            })
        })
    }

    /// Moves the compliant joints' springs under the load the step just measured (tared, so
    /// what deflects the arm is what touches the tool, and the tool's inertia).
    fn deflect(&mut self, dt: f64) {
        let Some(springs) = &mut self.springs else { return };
        let sensor = self.link_poses[self.model.sensor_link].rotation;
        let load: [f64; 6] = std::array::from_fn(|i| self.step_load[i] - self.tare[i]);
        let force = sensor * Vector3::new(load[0], load[1], load[2]);
        let torque = sensor * Vector3::new(load[3], load[4], load[5]);
        springs.step(&self.model.load_torques(&self.link_poses, &force, &torque), dt);
    }

    /// Whether anything needs the full solver: the gripper touches something, or the peg moves.
    fn interacting(&self) -> bool {
        self.gripper_touching() || self.peg_moving()
    }

    /// Whether the palm or a finger touches anything (the peg or the scenery).
    pub fn gripper_touching(&self) -> bool {
        let w = &self.world;
        self.bodies.tool().iter().any(|b| {
            w.bodies[*b]
                .colliders()
                .iter()
                .any(|c| w.narrow_phase.contact_pairs_with(*c).any(|p| p.has_any_active_contact()))
        })
    }

    /// Whether the peg moves faster than 1 mm/s or turns faster than 0.05 rad/s.
    pub fn peg_moving(&self) -> bool {
        let peg = &self.world.bodies[self.bodies.peg];
        // In the world's millimetres.
        peg.linvel().length() > 1.0 || peg.angvel().length() > 0.05
    }

    /// Takes the last physics step's wrist load (sensor frame, SI) into the sensor's window.
    /// `steps` is how many configured physics steps the sample stands for in the window.
    fn sample_wrist(&mut self, sample: [f64; 6], steps: u32) {
        self.step_load = sample;
        let (sum, n) = &mut self.window;
        for (s, v) in sum.iter_mut().zip(sample) {
            *s += v * f64::from(steps);
        }
        *n += steps;
        if *n >= self.sensor_window {
            self.raw = sum.map(|s| s / f64::from(*n));
            self.window = ([0.0; 6], 0);
        }
    }

    /// The wrist sensor's zeroed reading, without noise.
    pub fn wrench(&self) -> Wrench {
        Wrench {
            force: std::array::from_fn(|i| self.raw[i] - self.tare[i]),
            torque: std::array::from_fn(|i| self.raw[i + 3] - self.tare[i + 3]),
        }
    }

    /// Everything the bus nodes report now. Sensor noise, if configured, is drawn afresh.
    pub fn state(&mut self) -> CellState {
        let mut wrench = self.wrench();
        if self.config.sensor.noise {
            for i in 0..3 {
                wrench.force[i] += FORCE_NOISE[i] * gaussian(&mut self.noise);
                wrench.torque[i] += TORQUE_NOISE[i] * gaussian(&mut self.noise);
            }
        }
        // Joint torques carry the physical load on the flange (untared).
        let sensor = self.link_poses[self.model.sensor_link];
        let force = sensor.rotation * Vector3::new(self.raw[0], self.raw[1], self.raw[2]);
        let torque = sensor.rotation * Vector3::new(self.raw[3], self.raw[4], self.raw[5]);
        let tau = self.model.joint_torques(&self.link_poses, &force, &torque);
        let position = self.joint_positions();
        let deflection_rate = self.springs.as_ref().map_or([0.0; JOINTS], |s| s.rate);
        let joints = std::array::from_fn(|j| JointReading {
            position: position[j],
            velocity: self.drives.velocity[j] + deflection_rate[j],
            torque: tau[j],
            at_limit: self.drives.at_limit(j),
        });
        CellState { time: self.time, joints, gripper: self.gripper.reading(), wrench, peg: self.peg_pose() }
    }

    /// Pose of the peg (handle centre), world frame.
    pub fn peg_pose(&self) -> Isometry3<f64> {
        to_si_pose(self.world.bodies[self.bodies.peg].position())
    }

    /// Linear velocity of the peg, m/s.
    pub fn peg_velocity(&self) -> Vector3<f64> {
        world::to_si(self.world.bodies[self.bodies.peg].linvel())
    }

    /// Pose of the pinch point at the joints' angles, world frame.
    pub fn pinch_pose(&self) -> Isometry3<f64> {
        self.link_poses[self.model.pinch_link]
    }

    /// Pose of the wrist sensor frame, world frame.
    pub fn sensor_pose(&self) -> Isometry3<f64> {
        self.link_poses[self.model.sensor_link]
    }

    /// The joints' angles: the drives' commanded angles, deflected by the springs of a compliant
    /// arm.
    pub fn joint_positions(&self) -> [f64; JOINTS] {
        match &self.springs {
            Some(s) => std::array::from_fn(|j| self.drives.position[j] + s.deflection[j]),
            None => self.drives.position,
        }
    }

    /// World poses of every arm link (for drawing).
    pub fn link_poses(&self) -> &[Isometry3<f64>] {
        &self.link_poses
    }

    /// The physics world and its bodies, for the viewers' meshes ([`crate::scene`]).
    pub(crate) fn physics(&self) -> (&PhysicsWorld, &Bodies) {
        (&self.world, &self.bodies)
    }

    /// World pose of one moving part's body as simulated (the scenery's is the identity).
    pub fn part_pose(&self, part: Part) -> Isometry3<f64> {
        let body = match part {
            Part::Scenery(_) => return Isometry3::identity(),
            // Where the arm puts it: a link's body follows that pose while it is in the world,
            // and rests elsewhere while far from the peg ([`world::rest_far_links`]).
            Part::Link(i) => return self.link_poses.get(i).copied().unwrap_or_else(Isometry3::identity),
            Part::Palm => self.bodies.palm,
            Part::Finger(k) => self.bodies.fingers[k.min(1)],
            Part::Peg => self.bodies.peg,
        };
        to_si_pose(self.world.bodies[body].position())
    }

    /// The fingers' pad centres, world frame (for drawing).
    pub fn finger_positions(&self) -> [Point3<f64>; 2] {
        self.bodies.fingers.map(|f| {
            let body = &self.world.bodies[f];
            let collider = body.colliders().first().and_then(|c| self.world.colliders.get(*c));
            let p = collider.map_or(body.translation(), |c| c.position().translation);
            Point3::from(world::to_si(p))
        })
    }
}

/// One standard normal sample (Box–Muller).
fn gaussian(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.random_range(f64::MIN_POSITIVE..1.0);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The body of link `link`.
    fn link_handle(cell: &Cell, link: usize) -> rapier3d::prelude::RigidBodyHandle {
        cell.bodies.links.iter().find(|(l, _)| *l == link).expect("a link with a body").1
    }

    /// Whether the body of link `link` is in the world, and where it is.
    fn link_body(cell: &Cell, link: usize) -> (bool, Isometry3<f64>) {
        let body = &cell.world.bodies[link_handle(cell, link)];
        (body.is_enabled(), to_si_pose(body.position()))
    }

    #[test]
    fn links_far_from_the_peg_rest_out_of_the_world_and_come_back_where_the_arm_puts_them() {
        let mut cell = Cell::new(CellConfig::default()).expect("the default cell builds");
        cell.step_tick();
        // The shoulder's link, high above the basket, and the last of the wrist's.
        let (shoulder, wrist) = (1, cell.bodies.links.last().expect("moving links").0);
        assert!(!link_body(&cell, shoulder).0, "the shoulder's link is in the world, far from the peg");

        // The peg dropped into the shoulder's link: the link is back in the world where the arm
        // puts it, and pushes the peg out, farther than it could fall in the reset's settling.
        let collider = &cell.world.colliders[cell.world.bodies[link_handle(&cell, shoulder)].colliders()[0]];
        let centre = collider.shape().compute_aabb(&to_sim_pose(&cell.link_poses[shoulder])).center();
        let inside = Isometry3::from_parts(Translation3::from(world::to_si(centre)), UnitQuaternion::identity());
        cell.reset(0, &ResetOptions { peg_pose: Some(inside), ..ResetOptions::default() });
        let (in_world, pose) = link_body(&cell, shoulder);
        assert!(in_world, "the shoulder's link rests with the peg in it");
        let expected = cell.link_poses[shoulder];
        assert!((pose.translation.vector - expected.translation.vector).norm() < 1e-6, "{pose:?} vs {expected:?}");
        assert!(pose.rotation.angle_to(&expected.rotation) < 1e-5);
        let settle = 2.0 * f64::from(cell.sensor_window) * cell.config.physics.dt;
        let fall = 0.5 * 9.81 * settle * settle;
        let pushed = (cell.peg_pose().translation.vector - inside.translation.vector).norm();
        assert!(pushed > 2.0 * fall, "the peg moved {pushed} m, no more than falling ({fall} m)");
        // Whether the wrist's link is in the world follows its distance to the peg, as the
        // shoulder's does; here the peg is far from it.
        assert!(!link_body(&cell, wrist).0, "the wrist's link is in the world, far from the peg");
    }

    #[test]
    fn a_coarse_step_waits_while_a_resting_link_could_reach_the_peg_in_it() {
        let mut cell = Cell::new(CellConfig::default()).expect("the default cell builds");
        cell.step_tick();
        assert!(!link_body(&cell, 1).0, "the shoulder's link is in the world");
        let horizon = SENSOR_PERIOD as f32;
        assert!(cell.resting_links_stay_clear(horizon), "the arm at rest");
        // The first joint turning at 100 rad/s (far past its drive's limit) would sweep the
        // resting links across the basket within the period.
        cell.drives.velocity[0] = 100.0;
        assert!(!cell.resting_links_stay_clear(horizon), "the first joint at 100 rad/s");
        cell.drives.velocity[0] = 0.1;
        assert!(cell.resting_links_stay_clear(horizon), "the first joint at 0.1 rad/s");
    }
}
