//! The 2F-85's drive and readings.
//!
//! Like the real gripper, the drive follows a position request with a force limit: the velocity
//! command moves the requested opening (at most the stroke speed), which is kept within a few
//! millimetres of the actual opening so a blocked close squeezes at the force limit without
//! winding up. Both fingers push with the same force limit, so on an object their forces cancel
//! and the pair stays put. Object detection: the fingers stopped on something before closing
//! fully, squeezing.

use protocol::can::CommandMode;
use rapier3d::prelude::*;

use crate::config::GripperConfig;
use crate::world::{Bodies, MM, gripper_geometry as g};

/// Finger angle at full closure, rad (the 2F-85 driver joint's range).
pub const MAX_ANGLE: f64 = 0.8;
/// The stroke, m.
pub const STROKE: f64 = g::STROKE as f64 / MM;

/// How far the requested opening may lead the actual one, m.
const WINDUP: f64 = 0.002;
/// Gain from finger position error to finger velocity target, per physics step (the gain is this
/// over the step, 1/s). At 1.5 the velocity target would close the error one and a half times over
/// in a step: the fingers follow their request (which moves at most at the stroke speed) without
/// sloshing, and a finger blocked by the windup's 1 mm asks for 1.5 m/s at 1 ms steps, so its motor
/// saturates at the force limit. Measured at 1 ms steps: at 1 the grip is soft (a carried peg slips
/// 1.1 mm, against 0.05 mm at 1.5, and one held 1 mm off the hole's axis jams 22 mm deep); at 2 the
/// fingers overshoot every step, so closing in free air reads up to 10 N at the wrist (0.6 N at
/// 1.5); at 4 the scripted expert's wrist read over 15 N in 97 of 100 episodes.
const POSITION_GAIN_PER_STEP: f64 = 1.5;
/// How rigidly the joint motors track their velocity targets (force-based damping, kg/s inside
/// the world): far above the fingers' mass per substep, so a blocked finger's motor saturates at
/// its force limit. (Acceleration-based motors scale the force limit by the mass.)
const MOTOR_DAMPING: f32 = 1.0e6;
/// Centring of a squeezed pair: fraction of the force limit moved from one finger to the other
/// per millimetre of offset from the palm's centre, per mm/s of its rate, and at most.
const CENTRING_STIFFNESS: f64 = 0.1;
const CENTRING_DAMPING: f64 = 0.002;
const MAX_BIAS: f64 = 0.3;

/// How near a finger must be to an end of its travel for its joint to hold the limit there, mm,
/// beyond twice what it travels in the step. The limit's row takes an impulse only at an end,
/// and the motor's target lies inside the travel, so farther from both ends the row does
/// nothing; it is a quarter of each joint's rows, rebuilt every substep.
const LIMIT_MARGIN: f32 = 5.0;

/// Below this opening rate the fingers count as stopped, m/s.
const STALLED_RATE: f64 = 0.005;

/// Time constant of the finger velocity's low-pass filter, s.
const RATE_FILTER: f64 = 0.01;

/// The fastest a finger may move (mm/s) and still stop within `error` (mm) at its force
/// limit's `deceleration` (mm/s²): √(2 a e).
///
/// While the fingers touch nothing, each one's velocity target is held to it, so a finger far
/// from its request brakes in time instead of overshooting at the force limit. Without it, a
/// finger more than 0.05 mm off its request at a 20 N limit is force-limited, and its full
/// force, switching on the error's sign with a lead under one physics step, made the fingers
/// swing ±1 mm at 50 Hz in free air on a palm rigid with the wrist. While they touch
/// something it stays off: it softens the grasp (with it always on, the scripted expert's held
/// peg jammed in the hole in 41 of 100 episodes with the tip right).
fn stoppable_speed(deceleration: f64, error: f64) -> f64 {
    (2.0 * deceleration * error.abs()).sqrt()
}

/// The opening (m) of a finger angle (rad): linear over the stroke.
pub fn opening_of_angle(angle: f64) -> f64 {
    STROKE * (1.0 - angle / MAX_ANGLE)
}

/// The finger angle (rad) of an opening (m).
pub fn angle_of_opening(opening: f64) -> f64 {
    MAX_ANGLE * (1.0 - opening / STROKE)
}

/// What the gripper has been told to do.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GripperCommand {
    /// Finger velocity, rad/s (positive closes).
    pub velocity: f64,
    /// Grip force limit, N.
    pub force_limit: f64,
    /// Track the velocity, or hold the current request.
    pub mode: CommandMode,
}

/// What the gripper reports.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct GripperReading {
    /// Finger angle, rad (0 open).
    pub angle: f64,
    /// Finger velocity, rad/s (positive closes).
    pub velocity: f64,
    /// Squeeze force, N.
    pub force: f64,
    /// The fingers stopped on an object before closing fully.
    pub object_detected: bool,
    /// The fingers are moving.
    pub moving: bool,
}

/// The gripper's drive state.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct GripperDrive {
    pub command: GripperCommand,
    /// Requested opening, m.
    request: f64,
    /// Measured opening, m, and its rate, m/s.
    opening: f64,
    opening_rate: f64,
    force: f64,
    max_stroke_speed: f64,
    /// Mass of one finger, kg.
    finger_mass: f64,
    /// The pair's offset from the palm's centre at the previous step, mm.
    offset: f64,
}

impl GripperDrive {
    /// The drive at rest, open, holding.
    pub(crate) fn new(config: &GripperConfig) -> Self {
        Self {
            command: GripperCommand { velocity: 0.0, force_limit: config.default_force, mode: CommandMode::Hold },
            request: STROKE,
            opening: STROKE,
            opening_rate: 0.0,
            force: 0.0,
            max_stroke_speed: config.max_stroke_speed,
            finger_mass: config.finger_mass,
            offset: 0.0,
        }
    }

    /// Finger coordinates (mm, 0 = open, negative = closed) of both fingers.
    fn coordinates(world: &PhysicsWorld, bodies: &Bodies) -> [f64; 2] {
        let palm = world.bodies[bodies.palm].position();
        let coordinate = |i: usize, side: f64| {
            side * f64::from(palm.inverse_transform_point(world.bodies[bodies.fingers[i]].translation()).y)
        };
        [coordinate(0, -1.0), coordinate(1, 1.0)]
    }

    /// Sets the finger motors for the next physics step of length `dt`; `touching`: the fingers
    /// or the palm touch something.
    pub(crate) fn drive(&mut self, world: &mut PhysicsWorld, bodies: &Bodies, dt: f64, touching: bool) {
        let c = &self.command;
        if c.mode == CommandMode::Velocity {
            self.request += self.request_rate(c.velocity) * dt;
        }
        self.request = self.request.clamp(0.0, STROKE).clamp(self.opening - WINDUP, self.opening + WINDUP);
        // Each finger: a rigid velocity motor with a force limit, its target from the position
        // error (mm and mm/s inside the world). Blocked on the peg, both saturate at their limits:
        // the squeeze. The limits differ a little with the pair's offset from the palm's centre
        // (and its rate), which pushes the squeezed pair back to the centre as the real
        // gripper's linkage holds it there.
        let target = (self.request * MM - f64::from(g::STROKE)) / 2.0;
        let coordinates = Self::coordinates(world, bodies);
        let offset = (coordinates[1] - coordinates[0]) / 2.0;
        let offset_rate = (offset - self.offset) / dt;
        self.offset = offset;
        let bias = (CENTRING_STIFFNESS * offset + CENTRING_DAMPING * offset_rate).clamp(-MAX_BIAS, MAX_BIAS);
        let limit = c.force_limit.clamp(0.0, 235.0) * MM;
        for (i, (joint, coordinate)) in bodies.finger_joints.iter().zip(coordinates).enumerate() {
            // Finger 1 sits on the +y side: it pushes harder when the pair is off towards +y.
            let share = if i == 1 { 1.0 + bias } else { 1.0 - bias };
            let error = target - coordinate;
            let velocity = POSITION_GAIN_PER_STEP / dt * error;
            let velocity = if touching {
                velocity
            } else {
                let stoppable = stoppable_speed(limit * share / self.finger_mass, error);
                velocity.clamp(-stoppable, stoppable)
            };
            let room = LIMIT_MARGIN + 2.0 * world.bodies[bodies.fingers[i]].linvel().length() * dt as f32;
            let [closed, open] = g::FINGER_RANGE;
            let near_end = coordinate as f32 > open - room || (coordinate as f32) < closed + room;
            if let Some(j) = world.impulse_joints.get_mut(*joint, true) {
                j.data.set_motor_model(JointAxis::LinX, MotorModel::ForceBased);
                j.data.set_motor_velocity(JointAxis::LinX, velocity as f32, MOTOR_DAMPING);
                j.data.set_motor_max_force(JointAxis::LinX, (limit * share) as f32);
                if near_end {
                    j.data.set_limits(JointAxis::LinX, g::FINGER_RANGE);
                } else {
                    j.data.limit_axes.remove(JointAxesMask::LIN_X);
                }
            }
        }
    }

    /// Reads the fingers after a physics step of length `dt` with `substeps` solver substeps.
    pub(crate) fn measure(&mut self, world: &PhysicsWorld, bodies: &Bodies, dt: f64, substeps: f64) {
        let [a, b] = Self::coordinates(world, bodies);
        let opening = (f64::from(g::STROKE) + a + b) / MM;
        // Low-pass the rate (10 ms): contact jitter moves the pads by micrometres every step.
        let raw_rate = (opening - self.opening) / dt;
        self.opening_rate += (raw_rate - self.opening_rate) * (dt / RATE_FILTER).min(1.0);
        self.opening = opening;
        // The motors' impulses in the last substep, as a force (positive closes).
        let force = |joint| {
            world
                .impulse_joints
                .get(joint)
                .and_then(|j| j.data.motor(JointAxis::LinX))
                .map_or(0.0, |m| f64::from(m.impulse))
        };
        let [a, b] = bodies.finger_joints.map(force);
        self.force = 0.5 * (a + b) * substeps / dt / MM;
    }

    /// Whether the fingers are about still: near where they are asked to be (within 0.1 mm),
    /// slower than [`STALLED_RATE`], and asked to move no faster (a servo's small corrections).
    pub(crate) fn at_rest(&self) -> bool {
        let c = &self.command;
        let asked = match c.mode {
            CommandMode::Velocity => self.request_rate(c.velocity),
            CommandMode::Hold => 0.0,
        };
        // Asked past an end the request already sits at, the fingers stay.
        let asked =
            if (asked > 0.0 && self.request >= STROKE) || (asked < 0.0 && self.request <= 0.0) { 0.0 } else { asked };
        asked.abs() < STALLED_RATE
            && (self.request - self.opening).abs() < 1e-4
            && self.opening_rate.abs() < STALLED_RATE
    }

    /// The requested opening's rate at finger velocity `velocity` (rad/s, positive closes), m/s.
    fn request_rate(&self, velocity: f64) -> f64 {
        (-velocity * STROKE / MAX_ANGLE).clamp(-self.max_stroke_speed, self.max_stroke_speed)
    }

    /// The gripper's report.
    pub(crate) fn reading(&self) -> GripperReading {
        let opening_commanded = self.command.mode == CommandMode::Velocity && self.command.velocity < 0.0;
        let stalled = self.opening_rate.abs() < STALLED_RATE;
        let squeezing = self.force > 0.5 * self.command.force_limit.max(1.0);
        GripperReading {
            angle: angle_of_opening(self.opening),
            velocity: -self.opening_rate * MAX_ANGLE / STROKE,
            force: self.force.max(0.0),
            object_detected: !opening_commanded && stalled && squeezing && self.opening > 0.001,
            moving: !stalled,
        }
    }
}
