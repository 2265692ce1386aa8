//! Validation and clamping of the learner's 5-D action.

use nalgebra::Vector3;
use protocol::link::Action;

use crate::config::ActionLimits;

/// An action that passed validation, clamped to the limits, in f64.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Command {
    /// Pinch-point linear velocity, m/s, world frame; its norm is within the speed limit.
    pub linear_velocity: Vector3<f64>,
    /// Yaw rate, rad/s.
    pub yaw_rate: f64,
    /// Finger velocity, rad/s.
    pub finger_velocity: f64,
}

impl Command {
    /// Zero velocity everywhere: what the controller holds when it has no usable action.
    pub const HOLD: Self = Self { linear_velocity: Vector3::new(0.0, 0.0, 0.0), yaw_rate: 0.0, finger_velocity: 0.0 };

    /// The command as a wire action (what the observation reports as the last action).
    pub fn to_action(&self) -> Action {
        let v = self.linear_velocity.map(|c| c as f32);
        Action {
            linear_velocity: [v.x, v.y, v.z],
            yaw_rate: self.yaw_rate as f32,
            finger_velocity: self.finger_velocity as f32,
        }
    }
}

/// Why an action was rejected.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rejection {
    /// A component is NaN or infinite.
    NotFinite,
    /// A component is beyond `absurd_factor` times its limit.
    Absurd,
}

impl ActionLimits {
    /// Validates `action` and clamps it: the linear velocity is scaled down to the speed limit
    /// (keeping its direction), yaw and finger rates are clamped to theirs.
    pub fn apply(&self, action: &Action) -> Result<Command, Rejection> {
        let a = action.to_array().map(f64::from);
        if a.iter().any(|c| !c.is_finite()) {
            return Err(Rejection::NotFinite);
        }
        let v = Vector3::new(a[0], a[1], a[2]);
        let speed = v.norm();
        let absurd = speed > self.absurd_factor * self.max_linear_speed
            || a[3].abs() > self.absurd_factor * self.max_yaw_rate
            || a[4].abs() > self.absurd_factor * self.max_finger_velocity;
        if absurd {
            return Err(Rejection::Absurd);
        }
        let linear_velocity = if speed > self.max_linear_speed { v * (self.max_linear_speed / speed) } else { v };
        Ok(Command {
            linear_velocity,
            yaw_rate: a[3].clamp(-self.max_yaw_rate, self.max_yaw_rate),
            finger_velocity: a[4].clamp(-self.max_finger_velocity, self.max_finger_velocity),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn act(a: [f32; 5]) -> Action {
        Action::from_array(a)
    }

    #[test]
    fn clamps_preserving_direction() {
        let limits = ActionLimits::default();
        let c = limits.apply(&act([0.3, 0.4, 0.0, 2.0, -3.0])).unwrap();
        assert!((c.linear_velocity.norm() - 0.05).abs() < 1e-12);
        assert!((c.linear_velocity.x / c.linear_velocity.y - 0.75).abs() < 1e-6);
        assert_eq!(c.yaw_rate, limits.max_yaw_rate);
        assert_eq!(c.finger_velocity, -limits.max_finger_velocity);
        let small = limits.apply(&act([0.01, 0.0, -0.02, 0.1, 0.2])).unwrap();
        assert!((small.linear_velocity.z + 0.02).abs() < 1e-9);
    }

    #[test]
    fn rejects_non_finite_and_absurd() {
        let limits = ActionLimits::default();
        for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
            for i in 0..5 {
                let mut a = [0.0; 5];
                a[i] = bad;
                assert_eq!(limits.apply(&act(a)), Err(Rejection::NotFinite));
            }
        }
        for i in 0..5 {
            let mut a = [0.0; 5];
            a[i] = 1e30;
            assert_eq!(limits.apply(&act(a)), Err(Rejection::Absurd));
        }
    }
}
