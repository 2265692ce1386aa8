//! Ground truth for tests and rewards: where the tip and the hole are, how the star is turned,
//! how deep the peg is in. Free functions of a peg pose (so they apply to observed poses too)
//! and their shortcuts on the cell.

use nalgebra::{Isometry3, Point3, Vector3};

use crate::cell::Cell;
use crate::geometry::{STAR_PITCH, TIP_END_X};
use crate::world::MM;

/// The tip's two distinct orientations about the roll axis when the peg lies on a face.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TipOrientation {
    /// The star matches the hole.
    Right,
    /// The star is 30° off: the peg must be reoriented.
    Wrong,
}

/// The centre of the tip's end face, world frame.
pub fn tip_point(peg: &Isometry3<f64>) -> Point3<f64> {
    peg * Point3::new(f64::from(TIP_END_X) / MM, 0.0, 0.0)
}

/// Roll of the peg about its long axis, measured as the direction of world "up" in the peg's
/// y–z plane (0 when the peg's +z face is up), rad in (−π, π]. Meaningful while the long axis is
/// near horizontal: lying on a face, or held towards the hole.
pub fn roll(peg: &Isometry3<f64>) -> f64 {
    let up = peg.rotation.inverse() * Vector3::z();
    up.y.atan2(up.z)
}

/// Which handle face is up: 0 (+z), 1, 2, 3 in steps of 90° of roll.
pub fn roll_face(peg: &Isometry3<f64>) -> u8 {
    ((roll(peg) / std::f64::consts::FRAC_PI_2).round() as i64).rem_euclid(4) as u8
}

/// How far the star is turned from the hole's star, rad in [−30°, 30°).
pub fn star_misalignment(peg: &Isometry3<f64>) -> f64 {
    let pitch = f64::from(STAR_PITCH);
    (roll(peg) + pitch / 2.0).rem_euclid(pitch) - pitch / 2.0
}

/// The tip orientation: right within 15° of the hole's star, wrong otherwise.
pub fn tip_orientation(peg: &Isometry3<f64>) -> TipOrientation {
    if star_misalignment(peg).abs() < f64::from(STAR_PITCH) / 4.0 {
        TipOrientation::Right
    } else {
        TipOrientation::Wrong
    }
}

impl Cell {
    /// The centre of the hole's entrance on the socket's front face.
    pub fn hole_entrance(&self) -> Point3<f64> {
        Point3::from(self.config().layout.hole_entrance)
    }

    /// The point on the hole axis the insert reward measures the tip against.
    pub fn hole_target(&self) -> Point3<f64> {
        self.hole_entrance() + Vector3::y() * self.config().layout.hole_target_depth
    }

    /// The peg tip's end, world frame.
    pub fn tip_point(&self) -> Point3<f64> {
        tip_point(&self.peg_pose())
    }

    /// How far the tip's end is past the hole's entrance along the hole axis, m (negative outside).
    pub fn inserted_depth(&self) -> f64 {
        (self.tip_point() - self.hole_entrance()).dot(&Vector3::y())
    }

    /// The current tip orientation.
    pub fn tip_orientation(&self) -> TipOrientation {
        tip_orientation(&self.peg_pose())
    }

    /// Which handle face is up now.
    pub fn roll_face(&self) -> u8 {
        roll_face(&self.peg_pose())
    }
}
