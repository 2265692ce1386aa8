//! The controller's model of the arm: the 7-joint chain to the pinch point, read from the project's
//! URDF at start-up, and its forward kinematics and Jacobian with fixed-size types (no allocation).

use nalgebra::{Isometry3, SMatrix, Translation3, Unit, UnitQuaternion, Vector3};

/// The 6×7 pinch-point Jacobian.
pub type Jacobian = SMatrix<f64, 6, JOINTS>;

use crate::Error;

/// The robot description shipped with the project (Sawyer + FT300 + 2F-85).
pub const SAWYER_2F85_URDF: &str = include_str!("../../robot/sawyer_2f85.urdf");

/// Number of arm joints.
pub const JOINTS: usize = 7;

/// A joint vector.
pub type Joints = nalgebra::SVector<f64, JOINTS>;

/// One revolute joint of the chain.
#[derive(Debug, Clone, PartialEq)]
pub struct JointModel {
    /// The joint's name in the URDF.
    pub name: String,
    /// Pose of the joint frame in its parent link's frame (including any fixed joints before it).
    pub origin: Isometry3<f64>,
    /// Rotation axis in the joint frame.
    pub axis: Unit<Vector3<f64>>,
    /// Lower position limit, rad.
    pub lower: f64,
    /// Upper position limit, rad.
    pub upper: f64,
    /// Velocity limit, rad/s.
    pub velocity: f64,
    /// Effort limit, N·m.
    pub effort: f64,
}

/// The kinematic chain from the base to the pinch point.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotModel {
    /// The seven revolute joints, base to wrist.
    pub joints: [JointModel; JOINTS],
    /// Pose of the wrist sensor's frame in the last joint's frame.
    pub sensor: Isometry3<f64>,
    /// Pose of the pinch point in the last joint's frame.
    pub tool: Isometry3<f64>,
}

/// Where the pinch point is and how it moves: the result of one forward-kinematics pass.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Kinematics {
    /// Pose of the pinch point in the world (base) frame.
    pub pinch: Isometry3<f64>,
    /// Pose of the wrist sensor frame in the world frame.
    pub sensor: Isometry3<f64>,
    /// Geometric Jacobian of the pinch point, world frame: rows 0–2 linear, 3–5 angular velocity.
    pub jacobian: Jacobian,
}

fn pose(origin: &urdf_rs::Pose) -> Isometry3<f64> {
    let [x, y, z] = *origin.xyz;
    let [r, p, yaw] = *origin.rpy;
    // URDF rpy is fixed-axis x, y, z, i.e. R = Rz(yaw) Ry(p) Rx(r), which is nalgebra's convention.
    Isometry3::from_parts(Translation3::new(x, y, z), UnitQuaternion::from_euler_angles(r, p, yaw))
}

impl RobotModel {
    /// The project's own robot description.
    pub fn sawyer_2f85() -> Result<Self, Error> {
        Self::from_urdf(SAWYER_2F85_URDF, "right_arm_base_link", "ft300_sensor", "pinch")
    }

    /// Reads the chain from `base` to `tool` out of a URDF document; `sensor` names the link of the
    /// wrist sensor's frame, which must lie after the last revolute joint.
    pub fn from_urdf(urdf: &str, base: &str, sensor: &str, tool: &str) -> Result<Self, Error> {
        let robot = urdf_rs::read_from_string(urdf).map_err(|e| Error::RobotDescription(e.to_string()))?;
        let mut joints = Vec::with_capacity(JOINTS);
        let mut pending = Isometry3::identity();
        let mut sensor_pose = None;
        let mut link = base.to_owned();
        while link != tool {
            let joint =
                robot.joints.iter().find(|j| j.parent.link == link).ok_or_else(|| {
                    Error::RobotDescription(format!("no joint leaves link `{link}` towards `{tool}`"))
                })?;
            match joint.joint_type {
                urdf_rs::JointType::Fixed => pending *= pose(&joint.origin),
                urdf_rs::JointType::Revolute => {
                    let [x, y, z] = *joint.axis.xyz;
                    let axis = Unit::try_new(Vector3::new(x, y, z), 1e-9)
                        .ok_or_else(|| Error::RobotDescription(format!("joint `{}` has a zero axis", joint.name)))?;
                    joints.push(JointModel {
                        name: joint.name.clone(),
                        origin: pending * pose(&joint.origin),
                        axis,
                        lower: joint.limit.lower,
                        upper: joint.limit.upper,
                        velocity: joint.limit.velocity,
                        effort: joint.limit.effort,
                    });
                    pending = Isometry3::identity();
                }
                ref other => {
                    return Err(Error::RobotDescription(format!("joint `{}` is {other:?}", joint.name)));
                }
            }
            link.clone_from(&joint.child.link);
            if link == sensor {
                sensor_pose = Some(pending);
            }
        }
        let count = joints.len();
        let joints: [JointModel; JOINTS] = joints
            .try_into()
            .map_err(|_| Error::RobotDescription(format!("expected {JOINTS} revolute joints, found {count}")))?;
        let sensor = sensor_pose
            .ok_or_else(|| Error::RobotDescription(format!("link `{sensor}` is not after the last joint")))?;
        Ok(Self { joints, sensor, tool: pending })
    }

    /// Lower position limits.
    pub fn lower_limits(&self) -> Joints {
        Joints::from_fn(|i, _| self.joints[i].lower)
    }

    /// Upper position limits.
    pub fn upper_limits(&self) -> Joints {
        Joints::from_fn(|i, _| self.joints[i].upper)
    }

    /// Velocity limits.
    pub fn velocity_limits(&self) -> Joints {
        Joints::from_fn(|i, _| self.joints[i].velocity)
    }

    /// Forward kinematics and the pinch-point Jacobian at `q`.
    pub fn kinematics(&self, q: &Joints) -> Kinematics {
        let mut frame = Isometry3::identity();
        let mut axes = [Vector3::zeros(); JOINTS];
        let mut origins = [Vector3::zeros(); JOINTS];
        for (i, joint) in self.joints.iter().enumerate() {
            frame *= joint.origin;
            axes[i] = frame.rotation * joint.axis.into_inner();
            origins[i] = frame.translation.vector;
            frame *= UnitQuaternion::from_axis_angle(&joint.axis, q[i]);
        }
        let pinch = frame * self.tool;
        let p = pinch.translation.vector;
        let mut jacobian = Jacobian::zeros();
        for i in 0..JOINTS {
            jacobian.fixed_view_mut::<3, 1>(0, i).copy_from(&axes[i].cross(&(p - origins[i])));
            jacobian.fixed_view_mut::<3, 1>(3, i).copy_from(&axes[i]);
        }
        Kinematics { pinch, sensor: frame * self.sensor, jacobian }
    }
}
