//! Conversions from the wire's f32 poses to f64 geometry.

use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion};
use protocol::link::Pose;

/// The position of a pose.
pub fn position(p: &Pose) -> Point3<f64> {
    Point3::new(f64::from(p.position[0]), f64::from(p.position[1]), f64::from(p.position[2]))
}

/// The orientation of a pose (renormalised: the wire carries f32).
pub fn rotation(p: &Pose) -> UnitQuaternion<f64> {
    let [w, x, y, z] = p.orientation.map(f64::from);
    UnitQuaternion::new_normalize(Quaternion::new(w, x, y, z))
}

/// The pose as an isometry.
pub fn isometry(p: &Pose) -> Isometry3<f64> {
    Isometry3::from_parts(Translation3::from(position(p).coords), rotation(p))
}
