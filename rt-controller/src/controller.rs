//! The tick: one control cycle, a pure function of the controller's state and its input.
//!
//! A cycle has two halves around the learner. After SYNC the runner collects the nodes' state
//! frames into a [`BusSnapshot`] and sends the learner [`Controller::observe`]'s observation of it;
//! the learner answers with an action tagged with that observation's tick; then
//! [`Controller::tick`] runs with the same snapshot and the answer: judge the bus → wrench limit →
//! take the action → validate and clamp it → QP IK → output check → commands. An action that has
//! not arrived by the tick's action deadline is missing: zero velocity is held.

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3, Vector6};
use protocol::can::{CommandMode, Frame, JointIndex};
use protocol::link::{
    ActionMsg, EndReason, EpisodeCounters, EpisodeEnd, FaultSource, Observation, ObservationMsg, Pose, Tag,
};

use crate::Error;
use crate::action::{Command, Rejection};
use crate::bus_state::BusSnapshot;
use crate::config::ControllerConfig;
use crate::ik::{IkLimits, IkRequest, IkStatus, QpIk};
use crate::robot::{JOINTS, Joints, Kinematics, RobotModel};
use crate::safety::{BusVerdict, OutputContext, SafetyMonitor, check_output};

/// Everything the controller reads in one tick.
#[derive(Debug, Clone, PartialEq)]
pub struct TickInput {
    /// The robot's state as read off the bus for this tick.
    pub bus: BusSnapshot,
    /// The newest action received from the learner for this tick's observation, if any.
    pub action: Option<ActionMsg>,
    /// Other actions received since the previous tick (older, or for another tick): stale.
    pub stale_actions: u32,
    /// The learner asked to stop the episode.
    pub stop: bool,
}

/// Why the controller holds zero velocity this tick instead of following an action.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HoldReason {
    /// No valid action for this tick's observation arrived by its deadline.
    MissingAction,
    /// The action was non-finite or absurd.
    Rejected(Rejection),
    /// A bus node's state is missing this tick.
    BusIncomplete,
    /// No episode is running (or it ends this tick).
    Stopped,
}

/// Everything the controller writes in one tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickOutput {
    /// Joint velocity commands, rad/s.
    pub joint_velocity: [f64; JOINTS],
    /// Finger velocity command, rad/s.
    pub finger_velocity: f64,
    /// Grip force limit, N.
    pub grip_force: f64,
    /// Hold or track.
    pub mode: CommandMode,
    /// Set on the tick the episode ends.
    pub end: Option<EpisodeEnd>,
    /// How the IK found the joint velocities, when it ran.
    pub ik: Option<IkStatus>,
    /// Why zero velocity is held, when it is.
    pub hold: Option<HoldReason>,
}

impl TickOutput {
    fn hold(reason: HoldReason, grip_force: f64) -> Self {
        Self {
            joint_velocity: [0.0; JOINTS],
            finger_velocity: 0.0,
            grip_force,
            mode: CommandMode::Hold,
            end: None,
            ik: None,
            hold: Some(reason),
        }
    }

    /// The tick's command frames in bus order: seven joint commands, then the gripper command.
    pub fn command_frames(&self, bus_tick: u32) -> [Frame; JOINTS + 1] {
        let tick = bus_tick as u8;
        let mut frames = [Frame::GripperCommand {
            velocity: self.finger_velocity,
            force_limit: self.grip_force,
            tick,
            mode: self.mode,
        }; JOINTS + 1];
        for (j, frame) in JointIndex::all().zip(frames.iter_mut()) {
            *frame = Frame::JointCommand { joint: j, velocity: self.joint_velocity[j.get()], tick, mode: self.mode };
        }
        frames
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Phase {
    Idle,
    Running { episode: u32, tick: u32 },
}

/// Linear commands below this speed (m/s) mean "stay where you are".
const STILL_SPEED: f64 = 1e-4;

/// The control core. Deterministic: the same sequence of inputs gives bit-identical outputs.
/// Allocation-free after [`Controller::new`].
pub struct Controller {
    config: ControllerConfig,
    model: RobotModel,
    ik: QpIk,
    safety: SafetyMonitor,
    phase: Phase,
    counters: EpisodeCounters,
    /// Where the pinch point should be: the integral of the commanded velocity, kept within
    /// `max_position_error` of the measured position. `None` after a hold.
    reference: Option<Vector3<f64>>,
    /// The command executed during the previous tick (reported as the observation's last action).
    last_command: Command,
}

impl Controller {
    /// Builds the controller and its solver; every allocation happens here.
    pub fn new(config: ControllerConfig, model: RobotModel) -> Result<Self, Error> {
        config.validate()?;
        let limits = IkLimits {
            q_min: model.lower_limits(),
            q_max: model.upper_limits(),
            qdot_max: model.velocity_limits() * config.ik.velocity_scale,
            dt: config.tick_period,
        };
        let ik = QpIk::new(&config.ik, limits)?;
        let safety = SafetyMonitor::new(config.safety.clone());
        Ok(Self {
            config,
            model,
            ik,
            safety,
            phase: Phase::Idle,
            counters: EpisodeCounters::default(),
            reference: None,
            last_command: Command::HOLD,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &ControllerConfig {
        &self.config
    }

    /// The robot model.
    pub fn model(&self) -> &RobotModel {
        &self.model
    }

    /// The IK solver (for benchmarks and tests that compare against its pieces).
    pub fn ik(&self) -> &QpIk {
        &self.ik
    }

    /// The IK solver, mutably (for benchmarks that time a solve on its own).
    pub fn ik_mut(&mut self) -> &mut QpIk {
        &mut self.ik
    }

    /// The running episode and the tick it is at, if any.
    pub fn running(&self) -> Option<Tag> {
        match self.phase {
            Phase::Running { episode, tick } => Some(Tag { episode, tick }),
            Phase::Idle => None,
        }
    }

    /// Starts episode `episode` at tick 0 (the cell has been reset).
    pub fn start_episode(&mut self, episode: u32) {
        self.phase = Phase::Running { episode, tick: 0 };
        self.counters = EpisodeCounters::default();
        self.safety.reset();
        self.reference = None;
        self.last_command = Command::HOLD;
    }

    /// Runs the control path (kinematics, observation, action, twist, QP, output check) once on
    /// a made-up tick at the rest posture, then puts back every piece of state it touched. The
    /// first run of that path pays for cold caches and first touches of memory (and, under
    /// software emulation, for translating the code: about 18 ms there); a real-time loop calls
    /// this before its first deadline so that no tick pays it. The solver keeps nothing from one
    /// solve to the next, so what follows is exactly as without it.
    pub fn warm_up(&mut self) {
        let saved = (self.counters, self.reference, self.last_command, self.safety.clone());
        let q = Joints::from(self.config.ik.rest_posture);
        let mut bus = BusSnapshot::default();
        for (reading, &position) in bus.joints.iter_mut().zip(q.iter()) {
            reading.position = position;
        }
        let kin = self.model.kinematics(&q);
        let _ = observation(&bus, &kin, self.last_command.to_action());
        let tag = Tag { episode: 0, tick: 0 };
        let action =
            protocol::link::Action { linear_velocity: [0.01, 0.0, -0.01], yaw_rate: 0.1, finger_velocity: 0.1 };
        let input = TickInput { bus, action: Some(ActionMsg { tag, action }), stale_actions: 0, stop: false };
        let _ = self.act(&input, tag, &q, &kin);
        (self.counters, self.reference, self.last_command, self.safety) = saved;
    }

    /// This tick's observation of `bus`, while an episode runs.
    pub fn observe(&self, bus: &BusSnapshot) -> Option<ObservationMsg> {
        let tag = self.running()?;
        let q = joint_positions(bus);
        let kin = self.model.kinematics(&q);
        Some(ObservationMsg { tag, observation: observation(bus, &kin, self.last_command.to_action()) })
    }

    /// One control cycle.
    pub fn tick(&mut self, input: &TickInput) -> TickOutput {
        let grip = self.config.grip_force;
        let Some(tag) = self.running() else {
            return TickOutput::hold(HoldReason::Stopped, grip);
        };
        self.counters.actions_stale += input.stale_actions;
        let q = joint_positions(&input.bus);
        let kin = self.model.kinematics(&q);
        let verdict = self.safety.check_bus(&input.bus);
        let plausible =
            self.model.joints.iter().zip(q.iter()).all(|(j, &x)| (j.lower - 0.1..=j.upper + 0.1).contains(&x));

        let (mut out, end) = if let BusVerdict::Fault(source) = verdict {
            (TickOutput::hold(HoldReason::Stopped, grip), Some(EndReason::Fault(source)))
        } else if !plausible {
            (TickOutput::hold(HoldReason::Stopped, grip), Some(EndReason::Fault(FaultSource::InvalidState)))
        } else if self.safety.wrench_exceeded(&input.bus.wrist_force, &input.bus.wrist_torque) {
            (TickOutput::hold(HoldReason::Stopped, grip), Some(EndReason::WrenchLimit))
        } else if input.stop {
            (TickOutput::hold(HoldReason::Stopped, grip), Some(EndReason::Stopped))
        } else if tag.tick >= self.config.episode_ticks {
            (TickOutput::hold(HoldReason::Stopped, grip), Some(EndReason::Steps))
        } else if verdict != BusVerdict::Fresh {
            self.counters.bus_stale_ticks += 1;
            (TickOutput::hold(HoldReason::BusIncomplete, grip), None)
        } else {
            let out = self.act(input, tag, &q, &kin);
            let missed = matches!(out.hold, Some(HoldReason::MissingAction | HoldReason::Rejected(_)));
            if missed && self.safety.action_missed() {
                (TickOutput::hold(HoldReason::Stopped, grip), Some(EndReason::Watchdog))
            } else {
                (out, None)
            }
        };

        if out.hold.is_some() {
            self.reference = None;
            self.last_command = Command::HOLD;
        }
        match end {
            Some(reason) => {
                out.end = Some(EpisodeEnd { tag, reason, counters: self.counters });
                self.phase = Phase::Idle;
            }
            None => self.phase = Phase::Running { episode: tag.episode, tick: tag.tick + 1 },
        }
        out
    }

    /// Follows the learner's action for this tick: validate, clamp, IK, output check.
    fn act(&mut self, input: &TickInput, tag: Tag, q: &Joints, kin: &Kinematics) -> TickOutput {
        let grip = self.config.grip_force;
        let action = match input.action {
            Some(msg) if msg.tag == tag => msg.action,
            Some(_) => {
                self.counters.actions_stale += 1;
                self.counters.actions_missed += 1;
                return TickOutput::hold(HoldReason::MissingAction, grip);
            }
            None => {
                self.counters.actions_missed += 1;
                return TickOutput::hold(HoldReason::MissingAction, grip);
            }
        };
        let command = match self.config.action.apply(&action) {
            Ok(c) => c,
            Err(r) => {
                self.counters.actions_rejected += 1;
                return TickOutput::hold(HoldReason::Rejected(r), grip);
            }
        };
        self.safety.action_received();

        let twist = self.twist(&command, kin);
        let solution = self.ik.solve(&IkRequest { kinematics: kin, q, twist });
        if matches!(solution.status, IkStatus::Fallback(_)) {
            self.counters.qp_fallbacks += 1;
        }
        let linear_jacobian = kin.jacobian.fixed_rows::<3>(0).into_owned();
        let ctx = OutputContext {
            q,
            limits: self.ik.limits(),
            linear_jacobian: &linear_jacobian,
            pinch: &kin.pinch.translation.vector,
            workspace: &self.config.ik.workspace,
        };
        let (qdot, clamped) = check_output(solution.qdot, &ctx);
        if clamped {
            self.counters.output_clamps += 1;
        }
        self.last_command = command;
        TickOutput {
            joint_velocity: qdot.into(),
            finger_velocity: command.finger_velocity,
            grip_force: grip,
            mode: CommandMode::Velocity,
            end: None,
            ik: Some(solution.status),
            hold: None,
        }
    }

    /// The pinch twist the IK tracks: the commanded linear velocity plus a correction towards the
    /// integrated command; roll and pitch held pointing down; the commanded yaw rate. A zero
    /// linear command stops the pinch point where it is (the reference re-anchors there), so
    /// holding still never pushes into whatever the gripper touches.
    fn twist(&mut self, command: &Command, kin: &Kinematics) -> Vector6<f64> {
        let ik = &self.config.ik;
        let p = kin.pinch.translation.vector;
        let moving = command.linear_velocity.norm() > STILL_SPEED;
        let reference = self.reference.filter(|_| moving).unwrap_or(p);
        let error = (reference - p).cap_magnitude(ik.max_position_error);
        let linear =
            (command.linear_velocity + error * ik.position_gain).cap_magnitude(self.config.action.max_linear_speed);
        self.reference = Some(p + error + command.linear_velocity * self.config.tick_period);
        // Rotation vector that turns the tool's approach axis onto world −z (x and y parts only).
        let approach = kin.pinch.rotation * Vector3::z();
        let tilt = approach.cross(&-Vector3::z());
        Vector6::new(
            linear.x,
            linear.y,
            linear.z,
            ik.orientation_gain * tilt.x,
            ik.orientation_gain * tilt.y,
            command.yaw_rate,
        )
    }
}

fn joint_positions(bus: &BusSnapshot) -> Joints {
    Joints::from_fn(|i, _| bus.joints[i].position)
}

fn to_pose(iso: &Isometry3<f64>) -> Pose {
    let t = iso.translation.vector;
    let r = iso.rotation;
    Pose {
        position: [t.x as f32, t.y as f32, t.z as f32],
        orientation: [r.w as f32, r.i as f32, r.j as f32, r.k as f32],
    }
}

/// The observation (the paper's real-robot observation table) from one bus snapshot.
fn observation(bus: &BusSnapshot, kin: &Kinematics, last_action: protocol::link::Action) -> Observation {
    let [w, x, y, z] = bus.peg.orientation;
    let [px, py, pz] = bus.peg.position;
    let peg = Isometry3::from_parts(
        Translation3::new(px, py, pz),
        UnitQuaternion::new_normalize(Quaternion::new(w, x, y, z)),
    );
    let f32s = |v: [f64; 3]| v.map(|c| c as f32);
    Observation {
        joint_position: bus.joints.map(|j| j.position as f32),
        joint_velocity: bus.joints.map(|j| j.velocity as f32),
        joint_torque: bus.joints.map(|j| j.torque as f32),
        wrist_force: f32s(bus.wrist_force),
        wrist_torque: f32s(bus.wrist_torque),
        pinch_pose: to_pose(&kin.pinch),
        finger_angle: bus.gripper.angle as f32,
        finger_velocity: bus.gripper.velocity as f32,
        grasp: bus.gripper.object_detected,
        peg_pose: to_pose(&peg),
        peg_pose_in_pinch: to_pose(&(kin.pinch.inverse() * peg)),
        last_action,
    }
}
