//! Every tunable of the cell, with defaults that run (TOML, serde). SI units.

use serde::{Deserialize, Serialize};

use crate::Error;

/// The control tick the cell's nodes answer, s (20 Hz).
pub const CONTROL_TICK: f64 = 0.05;
/// The wrist sensor's sample period, s (100 Hz): its reading is the average over that window.
pub const SENSOR_PERIOD: f64 = 0.01;

/// The cell's configuration.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CellConfig {
    /// Physics integration.
    pub physics: PhysicsConfig,
    /// Where things stand.
    pub layout: Layout,
    /// The arm's drives.
    pub arm: ArmConfig,
    /// The 2F-85 gripper.
    pub gripper: GripperConfig,
    /// The wrist force/torque sensor.
    pub sensor: SensorConfig,
    /// Material of the peg.
    pub peg: PegConfig,
}

/// Rapier's integration settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PhysicsConfig {
    /// Physics step, s. 1 ms: the paper's MuJoCo cell stepped 0.5 ms, but here each step is
    /// split into solver substeps (250 µs at 4), and collision detection once per millisecond
    /// is enough at the cell's speeds (the arm moves at most 0.05 mm in a step). It halves the
    /// cost of a tick against 0.5 ms, with every physics test and the scripted expert's success
    /// unchanged; at 1.25 ms the scripted expert inserted none of 8 episodes, and 2 ms loses a
    /// held peg.
    pub dt: f64,
    /// Physics steps per control tick (50 × 1 ms = 50 ms).
    pub steps_per_tick: u32,
    /// Solver substeps per physics step while the gripper touches something or the peg moves.
    /// 4: in 15 s of carrying and turning, a held peg turns 0.23° in the grasp and slides
    /// 0.11 mm, against 0.12° and 0.23 mm with 6 at 0.5 ms steps (0.07° with 5 and 0.09° with 6
    /// at 1 ms), and the scripted expert inserts 100 of 100 with either tip orientation.
    pub solver_iterations: u32,
    /// Solver substeps per physics step while nothing interacts (the arm moving in free air over
    /// a resting peg).
    pub idle_solver_iterations: u32,
    /// Step a whole sensor period (10 ms) at once while nothing can start touching in it:
    /// the gripper touches nothing and its fingers stand still, the peg rests, and every collider
    /// on the arm and the gripper stays farther from what it can touch than twice the distance
    /// it can travel in the period plus 5 mm. The arm's joints still integrate at `dt`. About a
    /// quarter of a scripted episode's ticks are such free motion. Not with `arm.compliance`:
    /// its springs follow the wrist's load every step (with coarse steps the compliant arm
    /// strayed 0.28 mm from the rigid one's path in free air).
    pub coarse_free_motion: bool,
    /// Length of a coarse step's solver substeps, s (0.1–10 ms). 1 ms: at 5 ms the wrist read
    /// tens of newtons in free air (measured while the palm hung on a joint to the wrist, before
    /// 2026-12-24).
    pub coarse_substep: f64,
    /// Natural frequency of contacts between moving bodies, Hz.
    pub contact_frequency: f64,
    /// Natural frequency of contacts with fixed bodies (the floor, the slopes, the socket), Hz.
    /// 200: at 600, moving the arm 25 µm sideways in a tick while the fingers closed on a peg
    /// lying on the floor made the wrist read over 15 N, so the scripted expert with Gaussian
    /// noise of σ = 0.01 on its actions tripped the wrench limit in 25 of 40 episodes (0 of 40
    /// at 200), and insertion and blocking still behave as their tests require.
    pub static_contact_frequency: f64,
    /// Distance below which contacts are predicted, m (0.5 mm: the hole's 1 mm clearance must not
    /// make every wall of the socket a contact).
    pub prediction_distance: f64,
}

impl Default for PhysicsConfig {
    fn default() -> Self {
        Self {
            dt: 0.001,
            steps_per_tick: 50,
            solver_iterations: 4,
            idle_solver_iterations: 2,
            coarse_free_motion: true,
            coarse_substep: 0.001,
            contact_frequency: 300.0,
            static_contact_frequency: 200.0,
            prediction_distance: 0.0005,
        }
    }
}

/// Positions of the basket and the socket, world frame (the robot base is the origin).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Layout {
    /// Centre of the basket floor's top face, m (a peg lying on it has its centre 10 mm higher).
    pub basket_floor: [f64; 3],
    /// Half-size of the flat floor, m (the paper's 20 × 20 cm base).
    pub basket_half_size: f64,
    /// Height the 45° slopes rise above the floor, m.
    pub slope_height: f64,
    /// Centre of the hole's entrance on the socket's front face, m; the hole axis is world +y.
    pub hole_entrance: [f64; 3],
    /// Depth along the hole axis of the point the insert reward measures the tip against, m.
    pub hole_target_depth: f64,
}

impl Default for Layout {
    fn default() -> Self {
        Self {
            basket_floor: [0.62, 0.0, 0.07],
            basket_half_size: 0.10,
            slope_height: 0.08,
            hole_entrance: [0.62, 0.25, 0.19],
            hole_target_depth: 0.020,
        }
    }
}

/// The arm's drives.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ArmConfig {
    /// Joint angles at the start of an episode, rad.
    pub start_posture: [f64; 7],
    /// Acceleration limit of every drive, rad/s² (ours: the facts file has none).
    pub max_acceleration: f64,
    /// The joints' yield to a load on the wrist (`[arm.compliance]`; an empty table takes the
    /// defaults). Absent by default: the arm then follows its commands exactly, whatever it
    /// touches.
    pub compliance: Option<JointCompliance>,
}

impl Default for ArmConfig {
    fn default() -> Self {
        Self {
            start_posture: [-0.2909, -1.2200, 0.0437, 1.5734, -0.0160, 1.2177, 3.0719],
            max_acceleration: 10.0,
            compliance: None,
        }
    }
}

/// Each joint as a spring and damper between its commanded angle and its actual one, loaded by
/// the wrist's measured load: a touch deflects the arm instead of meeting an infinitely stiff one.
/// The defaults are MuJoCo Menagerie's Sawyer position servos (simulation values, not hardware
/// figures): stiffness 800 N·m/rad and damping 80 N·m·s/rad on joints 0–3, 500 and 50 on 4–6,
/// armature 1 kg·m² on every joint. In free air nothing loads the wrist but the tool's own
/// inertia, so the arm follows its commands as the rigid one does.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct JointCompliance {
    /// Stiffness of each joint about its commanded angle, N·m/rad.
    pub stiffness: [f64; 7],
    /// Damping of each joint's deflection, N·m·s/rad.
    pub damping: [f64; 7],
    /// Inertia each joint's deflection moves, kg·m² (the servo's armature; the links' own
    /// inertia is left out).
    pub inertia: [f64; 7],
}

impl Default for JointCompliance {
    fn default() -> Self {
        Self {
            stiffness: [800.0, 800.0, 800.0, 800.0, 500.0, 500.0, 500.0],
            damping: [80.0, 80.0, 80.0, 80.0, 50.0, 50.0, 50.0],
            inertia: [1.0; 7],
        }
    }
}

/// The 2F-85.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GripperConfig {
    /// Largest opening speed of the stroke, m/s (datasheet: 0.02–0.15).
    pub max_stroke_speed: f64,
    /// Grip force limit when a command gives none, N (datasheet: 20–235).
    pub default_force: f64,
    /// Mass of each finger, kg; the palm gets the rest of the gripper's 0.925 kg. Heavier
    /// fingers (relative to the 45 g peg) let the solver hold a peg without it turning in the
    /// grasp: 0.05 kg creeps ~0.5° in 6 s of carrying and turning, 0.2 kg ~0.06°.
    pub finger_mass: f64,
    /// Friction coefficient of the finger pads.
    pub pad_friction: f64,
}

impl Default for GripperConfig {
    fn default() -> Self {
        Self { max_stroke_speed: 0.15, default_force: 20.0, finger_mass: 0.2, pad_friction: 1.0 }
    }
}

/// The FT300.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SensorConfig {
    /// Add the datasheet's noise (σ = 1.2, 1.2, 0.5 N and 0.02, 0.02, 0.12 N·m per sample).
    pub noise: bool,
}

/// The peg's material.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PegConfig {
    /// Density, kg/m³ (1250 gives about 45 g).
    pub density: f64,
    /// Friction coefficient.
    pub friction: f64,
    /// Restitution.
    pub restitution: f64,
}

impl Default for PegConfig {
    fn default() -> Self {
        Self { density: 1250.0, friction: 0.8, restitution: 0.1 }
    }
}

impl CellConfig {
    /// Parses a TOML document; missing keys take their defaults, unknown keys are errors.
    pub fn from_toml(text: &str) -> Result<Self, Error> {
        let config: Self = toml::from_str(text).map_err(|e| Error::Config(e.to_string()))?;
        config.validate()?;
        Ok(config)
    }

    /// Reads and validates a TOML file; every error names the file.
    pub fn from_file(path: &std::path::Path) -> Result<Self, Error> {
        let named = |e: &dyn std::fmt::Display| Error::Config(format!("{}: {e}", path.display()));
        let text = std::fs::read_to_string(path).map_err(|e| named(&e))?;
        Self::from_toml(&text).map_err(|e| match e {
            Error::Config(message) => named(&message),
            other => other,
        })
    }

    /// Checks that every value is usable.
    pub fn validate(&self) -> Result<(), Error> {
        let positive = [
            ("physics.dt", self.physics.dt),
            ("physics.contact_frequency", self.physics.contact_frequency),
            ("physics.static_contact_frequency", self.physics.static_contact_frequency),
            ("physics.prediction_distance", self.physics.prediction_distance),
            ("physics.coarse_substep", self.physics.coarse_substep),
            ("layout.basket_half_size", self.layout.basket_half_size),
            ("layout.slope_height", self.layout.slope_height),
            ("arm.max_acceleration", self.arm.max_acceleration),
            ("gripper.max_stroke_speed", self.gripper.max_stroke_speed),
            ("gripper.finger_mass", self.gripper.finger_mass),
            ("gripper.pad_friction", self.gripper.pad_friction),
            ("peg.density", self.peg.density),
            ("peg.friction", self.peg.friction),
        ];
        let compliance = self.arm.compliance.iter().flat_map(|c| {
            let each = |name: &'static str, values: [f64; 7]| values.into_iter().map(move |v| (name, v));
            each("arm.compliance.stiffness", c.stiffness).chain(each("arm.compliance.inertia", c.inertia))
        });
        for (name, v) in positive.into_iter().chain(compliance) {
            if !(v.is_finite() && v > 0.0) {
                return Err(Error::Config(format!("{name} must be a positive number, got {v}")));
            }
        }
        if let Some(c) = &self.arm.compliance
            && c.damping.iter().any(|d| !(d.is_finite() && *d >= 0.0))
        {
            return Err(Error::Config("arm.compliance.damping must be zero or positive".into()));
        }
        if self.physics.steps_per_tick == 0
            || self.physics.solver_iterations == 0
            || self.physics.idle_solver_iterations == 0
        {
            return Err(Error::Config("physics.steps_per_tick and the solver iterations must be at least 1".into()));
        }
        let tick = self.physics.dt * f64::from(self.physics.steps_per_tick);
        if (tick - CONTROL_TICK).abs() > 1e-9 {
            return Err(Error::Config(format!(
                "physics.dt × physics.steps_per_tick must be the 50 ms control tick, got {:.4} s",
                tick
            )));
        }
        if self.physics.dt > SENSOR_PERIOD {
            return Err(Error::Config("physics.dt must be at most the wrist sensor's 10 ms sample period".into()));
        }
        // At most 100 substeps in a coarse step, at least one.
        if !(SENSOR_PERIOD / 100.0..=SENSOR_PERIOD).contains(&self.physics.coarse_substep) {
            return Err(Error::Config(format!(
                "physics.coarse_substep must be within 0.0001–0.01 s, got {}",
                self.physics.coarse_substep
            )));
        }
        if self.gripper.finger_mass >= 0.4 {
            return Err(Error::Config("gripper.finger_mass must leave mass for the palm (< 0.4 kg)".into()));
        }
        if !(20.0..=235.0).contains(&self.gripper.default_force) {
            return Err(Error::Config("gripper.default_force must be within 20–235 N".into()));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn physics(text: &str) -> Result<CellConfig, Error> {
        CellConfig::from_toml(&format!("[physics]\n{text}"))
    }

    #[test]
    fn the_physics_step_must_divide_the_control_tick_into_sensor_windows() {
        assert!(CellConfig::default().validate().is_ok());
        assert!(physics("dt = 0.0005\nsteps_per_tick = 100").is_ok());
        let short = physics("dt = 0.0005").unwrap_err().to_string();
        assert!(short.contains("50 ms control tick") && short.contains("0.0250"), "{short}");
        let coarse = physics("dt = 0.025\nsteps_per_tick = 2").unwrap_err().to_string();
        assert!(coarse.contains("10 ms sample period"), "{coarse}");
        for substep in ["1e-9", "0.02", "-0.001"] {
            let bad = physics(&format!("coarse_substep = {substep}")).unwrap_err().to_string();
            assert!(bad.contains("physics.coarse_substep"), "{bad}");
        }
        assert!(physics("coarse_substep = 0.0025").is_ok());
    }

    #[test]
    fn an_empty_compliance_table_takes_the_defaults_and_bad_values_are_refused() {
        assert_eq!(CellConfig::default().arm.compliance, None);
        let on = CellConfig::from_toml("[arm.compliance]").unwrap();
        assert_eq!(on.arm.compliance, Some(JointCompliance::default()));
        let soft = CellConfig::from_toml("[arm.compliance]\nstiffness = [1, 2, 3, 4, 5, 6, 0]").unwrap_err();
        assert!(soft.to_string().contains("arm.compliance.stiffness must be a positive number, got 0"), "{soft}");
        let damping = CellConfig::from_toml("[arm.compliance]\ndamping = [1, 2, 3, 4, 5, 6, -1]").unwrap_err();
        assert!(damping.to_string().contains("arm.compliance.damping"), "{damping}");
        assert!(CellConfig::from_toml("[arm.compliance]\nstiffness = [1, 2]").is_err());
    }
}
