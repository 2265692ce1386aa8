//! Every tunable of the controller, with defaults that run (TOML, serde).
//!
//! A file holds any subset of the keys, in the tables below (`[action]`, `[ik]`, `[safety]`,
//! `[deadlines]`); a missing key keeps its default, an unknown key is an error.
//! `peg config --default` writes every key with its default value.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::Error;

/// The controller's configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ControllerConfig {
    /// Control period, s (the paper's 20 Hz).
    pub tick_period: f64,
    /// Actions per episode (the paper's 600).
    pub episode_ticks: u32,
    /// Limits applied to the learner's actions.
    pub action: ActionLimits,
    /// Differential inverse kinematics.
    pub ik: IkConfig,
    /// Safety monitor.
    pub safety: SafetyConfig,
    /// The runner's real-time windows within a tick, and its tick counts.
    pub deadlines: DeadlineConfig,
    /// Grip force limit sent with every gripper command, N (the 2F-85 does 20–235 N). 20 N
    /// holds the 45 g peg against the 15 N wrench limit with margin; in the simulated cell, harder
    /// squeezes of a peg lying on the floor build spurious vertical contact forces.
    pub grip_force: f64,
}

impl Default for ControllerConfig {
    fn default() -> Self {
        Self {
            tick_period: 0.05,
            episode_ticks: 600,
            action: ActionLimits::default(),
            ik: IkConfig::default(),
            safety: SafetyConfig::default(),
            deadlines: DeadlineConfig::default(),
            grip_force: 20.0,
        }
    }
}

/// Limits of the 5-D action.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ActionLimits {
    /// Largest pinch-point speed, m/s (the paper's 0.05); faster commands are scaled down.
    pub max_linear_speed: f64,
    /// Largest yaw rate, rad/s.
    pub max_yaw_rate: f64,
    /// Largest finger velocity, rad/s (150 mm/s of stroke ≈ 1.41 rad/s of finger angle).
    pub max_finger_velocity: f64,
    /// An action component beyond this many times its limit is not clamped but rejected as absurd.
    pub absurd_factor: f64,
}

impl Default for ActionLimits {
    fn default() -> Self {
        Self { max_linear_speed: 0.05, max_yaw_rate: 1.0, max_finger_velocity: 1.4, absurd_factor: 100.0 }
    }
}

/// An axis-aligned box, world frame, metres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Aabb {
    /// Lower corner.
    pub min: [f64; 3],
    /// Upper corner.
    pub max: [f64; 3],
}

/// The QP's weights, gains and limits.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct IkConfig {
    /// Weight of the linear-velocity rows of the tracking error.
    pub linear_weight: f64,
    /// Weight of the angular-velocity rows, m²/rad².
    pub angular_weight: f64,
    /// Damping λ of ‖q̇ − q̇_posture‖².
    pub damping: f64,
    /// Gain pulling the arm towards `rest_posture` in the null space, 1/s.
    pub posture_gain: f64,
    /// Posture the null-space term pulls towards, rad.
    pub rest_posture: [f64; 7],
    /// Proportional gain holding the gripper pointing down (roll and pitch), 1/s.
    pub orientation_gain: f64,
    /// Gain of the Cartesian position correction towards the integrated command, 1/s.
    pub position_gain: f64,
    /// The integrated command is kept within this distance of the measured pinch point, m (so a
    /// blocked motion never winds up).
    pub max_position_error: f64,
    /// Fraction of the URDF joint velocity limits the QP may use.
    pub velocity_scale: f64,
    /// Distance kept from the joint position limits, rad.
    pub joint_margin: f64,
    /// Fraction of the remaining distance to a position or workspace limit that one tick may
    /// cover, so the arm slows down as it approaches a limit and stops before it.
    pub limit_approach: f64,
    /// Where the pinch point may go.
    pub workspace: Aabb,
    /// Interior-point iteration cap of the QP.
    pub max_iterations: u32,
}

/// The arm's posture at the start of an episode: pinch point at (0.62, 0, 0.22) m, pointing down,
/// tool x axis along world y (found by numerical IK; `tests/kinematics.rs` checks it).
pub const START_POSTURE: [f64; 7] = [-0.2909, -1.2200, 0.0437, 1.5734, -0.0160, 1.2177, 3.0719];

impl Default for IkConfig {
    fn default() -> Self {
        Self {
            linear_weight: 1.0,
            angular_weight: 0.1,
            damping: 1e-4,
            posture_gain: 0.2,
            rest_posture: START_POSTURE,
            orientation_gain: 2.0,
            position_gain: 2.0,
            max_position_error: 0.005,
            velocity_scale: 0.5,
            joint_margin: 0.05,
            limit_approach: 0.5,
            workspace: Aabb { min: [0.30, -0.35, 0.09], max: [0.95, 0.45, 0.55] },
            max_iterations: 50,
        }
    }
}

/// The safety monitor's thresholds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SafetyConfig {
    /// Limit on each principal axis of the wrist force, N (the paper's 15 N).
    pub force_limit: f64,
    /// Limit on each principal axis of the wrist torque, N·m.
    pub torque_limit: f64,
    /// Consecutive ticks without a valid action before the watchdog ends the episode.
    pub watchdog_ticks: u32,
    /// Consecutive ticks a bus node may be missing or stale before a fault stop.
    pub stale_ticks: u32,
}

impl Default for SafetyConfig {
    fn default() -> Self {
        Self { force_limit: 15.0, torque_limit: 2.0, watchdog_ticks: 10, stale_ticks: 3 }
    }
}

/// When, within a tick, the runner stops waiting; and its tick counts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DeadlineConfig {
    /// Real time: how long after SYNC the runner waits at most for the nodes' state frames, s.
    pub state_window: f64,
    /// Real time: how long after the tick's deadline the learner's action may arrive, s; more
    /// than the state window, and short enough of the period to leave the tick its work. (A tick
    /// that starts late still gives the nodes their state window, and may leave the learner less.)
    pub action_deadline: f64,
    /// Ticks a cell reset may take before the episode start is refused.
    pub reset_timeout_ticks: u32,
    /// Heartbeat period of the controller node, ticks.
    pub heartbeat_ticks: u32,
}

impl Default for DeadlineConfig {
    fn default() -> Self {
        Self { state_window: 0.010, action_deadline: 0.040, reset_timeout_ticks: 100, heartbeat_ticks: 20 }
    }
}

impl ControllerConfig {
    /// Parses a TOML document; missing keys take their defaults, unknown keys are errors.
    pub fn from_toml(text: &str) -> Result<Self, Error> {
        let config: Self = toml::from_str(text).map_err(|e| Error::Config(e.to_string()))?;
        config.validate()?;
        Ok(config)
    }

    /// Reads and validates a TOML file; every error names the file.
    pub fn from_file(path: &Path) -> Result<Self, Error> {
        let named = |e: &dyn core::fmt::Display| Error::Config(format!("{}: {e}", path.display()));
        let text = std::fs::read_to_string(path).map_err(|e| named(&e))?;
        Self::from_toml(&text).map_err(|e| match e {
            Error::Config(message) => named(&message),
            other => other,
        })
    }

    /// The file's configuration, or the defaults where there is no file.
    pub fn from_file_or_default(path: Option<&Path>) -> Result<Self, Error> {
        path.map_or_else(|| Ok(Self::default()), Self::from_file)
    }

    /// The configuration as a TOML document that [`Self::from_toml`] reads back.
    pub fn to_toml(&self) -> String {
        // Plain numbers, strings and tables: serialising them cannot fail.
        toml::to_string_pretty(self).unwrap_or_default()
    }

    /// Checks that every value is usable.
    pub fn validate(&self) -> Result<(), Error> {
        let positive = [
            ("tick_period", self.tick_period),
            ("action.max_linear_speed", self.action.max_linear_speed),
            ("action.max_yaw_rate", self.action.max_yaw_rate),
            ("action.max_finger_velocity", self.action.max_finger_velocity),
            ("ik.linear_weight", self.ik.linear_weight),
            ("ik.angular_weight", self.ik.angular_weight),
            ("ik.damping", self.ik.damping),
            ("ik.max_position_error", self.ik.max_position_error),
            ("ik.velocity_scale", self.ik.velocity_scale),
            ("ik.limit_approach", self.ik.limit_approach),
            ("safety.force_limit", self.safety.force_limit),
            ("safety.torque_limit", self.safety.torque_limit),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(Error::Config(format!("{name} must be a positive number, got {v}")));
            }
        }
        if self.action.absurd_factor < 1.0 {
            return Err(Error::Config("action.absurd_factor must be at least 1".into()));
        }
        if self.ik.limit_approach > 1.0 || self.ik.velocity_scale > 1.0 {
            return Err(Error::Config("ik.limit_approach and ik.velocity_scale must be at most 1".into()));
        }
        let w = &self.ik.workspace;
        // Written so that a NaN bound fails too.
        if (0..3).any(|i| w.min[i].partial_cmp(&w.max[i]) != Some(core::cmp::Ordering::Less)) {
            return Err(Error::Config("ik.workspace.min must be below ik.workspace.max on every axis".into()));
        }
        if self.episode_ticks == 0 || self.safety.watchdog_ticks == 0 || self.safety.stale_ticks == 0 {
            return Err(Error::Config("episode_ticks, watchdog_ticks and stale_ticks must be at least 1".into()));
        }
        let d = &self.deadlines;
        // Written so that NaN fails too.
        if !(d.state_window > 0.0 && d.state_window < d.action_deadline && d.action_deadline < self.tick_period) {
            return Err(Error::Config(format!(
                "need 0 < deadlines.state_window ({} s) < deadlines.action_deadline ({} s) < tick_period ({} s)",
                d.state_window, d.action_deadline, self.tick_period
            )));
        }
        if d.reset_timeout_ticks == 0 || d.heartbeat_ticks == 0 {
            return Err(Error::Config("deadlines.reset_timeout_ticks and heartbeat_ticks must be at least 1".into()));
        }
        if !(20.0..=235.0).contains(&self.grip_force) {
            return Err(Error::Config(format!("grip_force must be within 20–235 N, got {}", self.grip_force)));
        }
        Ok(())
    }

    /// A 64-bit FNV-1a digest of what a learner is built for, exchanged in the learner-link
    /// handshake: the tick period, the episode length, the action limits and the safety
    /// thresholds (which end episodes). The controller's own IK gains, deadlines and grip force
    /// are left out: a learner cannot tell them apart.
    pub fn digest(&self) -> u64 {
        #[derive(Serialize)]
        struct LearnerFacing<'a> {
            tick_period: f64,
            episode_ticks: u32,
            action: &'a ActionLimits,
            safety: &'a SafetyConfig,
        }
        let facing = LearnerFacing {
            tick_period: self.tick_period,
            episode_ticks: self.episode_ticks,
            action: &self.action,
            safety: &self.safety,
        };
        let text = toml::to_string(&facing).unwrap_or_default();
        text.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_defaults_validate() {
        assert!(ControllerConfig::default().validate().is_ok());
    }

    #[test]
    fn the_defaults_written_out_read_back_the_same() {
        let defaults = ControllerConfig::default();
        assert_eq!(ControllerConfig::from_toml(&defaults.to_toml()).unwrap(), defaults);
    }

    #[test]
    fn the_digest_changes_with_what_a_learner_is_built_for_and_only_with_that() {
        let base = ControllerConfig::default();
        let digest = base.digest();
        let mut learner_facing = Vec::new();
        learner_facing.push(ControllerConfig { episode_ticks: 300, ..base.clone() });
        learner_facing.push(ControllerConfig { tick_period: 0.1, ..base.clone() });
        let mut c = base.clone();
        c.action.max_linear_speed = 0.1;
        learner_facing.push(c);
        let mut c = base.clone();
        c.safety.force_limit = 20.0;
        learner_facing.push(c);
        for c in &learner_facing {
            assert_ne!(c.digest(), digest, "{c:?}");
        }
        let mut own = base.clone();
        own.deadlines.action_deadline = 0.03;
        own.ik.damping = 1e-3;
        own.grip_force = 30.0;
        assert_eq!(own.digest(), digest);
    }

    #[test]
    fn deadlines_out_of_order_or_past_the_period_are_refused() {
        for (window, deadline) in [(0.0, 0.04), (0.04, 0.04), (0.01, 0.05), (f64::NAN, 0.04), (0.01, f64::NAN)] {
            let mut config = ControllerConfig::default();
            config.deadlines.state_window = window;
            config.deadlines.action_deadline = deadline;
            assert!(matches!(config.validate(), Err(Error::Config(_))), "window {window} deadline {deadline}");
        }
    }

    #[test]
    fn an_empty_or_nan_workspace_axis_is_refused() {
        for (min, max) in [(0.5, 0.5), (0.6, 0.5), (f64::NAN, 0.5), (0.3, f64::NAN)] {
            let mut config = ControllerConfig::default();
            config.ik.workspace.min[1] = min;
            config.ik.workspace.max[1] = max;
            assert!(matches!(config.validate(), Err(Error::Config(_))), "min {min} max {max}");
        }
    }
}
