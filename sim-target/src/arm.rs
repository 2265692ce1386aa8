//! The simulated Sawyer: its links from the URDF, the joint drives that track velocity commands,
//! and the joint torques (gravity plus the wrist load mapped through the Jacobian).
//!
//! The arm is kinematic in the physics world: the drives integrate their velocities, and every
//! physics step places the link bodies at the resulting poses, deflected by the joints' springs
//! when the arm is configured compliant. SI units, f64.

use nalgebra::{Isometry3, Translation3, Unit, UnitQuaternion, Vector3};
use protocol::can::CommandMode;

use crate::Error;
use crate::config::JointCompliance;

/// The project's robot description (shared with the controller's own model).
pub const URDF: &str = include_str!("../../robot/sawyer_2f85.urdf");

/// Arm joints.
pub const JOINTS: usize = 7;

/// A collision primitive of a link, in the link frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Primitive {
    /// A sphere.
    Sphere {
        /// Radius, m.
        radius: f64,
    },
    /// A cylinder along the frame's z axis.
    Cylinder {
        /// Radius, m.
        radius: f64,
        /// Length, m.
        length: f64,
    },
}

/// One link of the chain.
#[derive(Debug, Clone)]
pub struct Link {
    /// The URDF name.
    pub name: String,
    /// Pose of the link frame in its parent's frame at zero joint angle.
    pub origin: Isometry3<f64>,
    /// The revolute joint that moves this link, if any: its index and axis (link frame).
    pub joint: Option<(usize, Unit<Vector3<f64>>)>,
    /// Mass, kg.
    pub mass: f64,
    /// Centre of mass in the link frame, m.
    pub com: Vector3<f64>,
    /// Collision primitives and their poses in the link frame.
    pub collisions: Vec<(Isometry3<f64>, Primitive)>,
}

/// Position and velocity limits of one joint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointLimits {
    /// Lower position limit, rad.
    pub lower: f64,
    /// Upper position limit, rad.
    pub upper: f64,
    /// Velocity limit, rad/s.
    pub velocity: f64,
}

/// The chain from the base to the pinch point, in URDF order (each link's parent precedes it).
#[derive(Debug, Clone)]
pub struct ArmModel {
    /// The links, base first.
    pub links: Vec<Link>,
    /// The joints' limits.
    pub limits: [JointLimits; JOINTS],
    /// Index of the link that carries the wrist sensor's frame.
    pub sensor_link: usize,
    /// Index of the pinch-point link.
    pub pinch_link: usize,
}

fn iso(pose: &urdf_rs::Pose) -> Isometry3<f64> {
    let [x, y, z] = *pose.xyz;
    let [r, p, w] = *pose.rpy;
    Isometry3::from_parts(Translation3::new(x, y, z), UnitQuaternion::from_euler_angles(r, p, w))
}

impl ArmModel {
    /// Reads the project's URDF.
    pub fn sawyer_2f85() -> Result<Self, Error> {
        Self::from_urdf(URDF)
    }

    /// Reads the chain `right_arm_base_link` → … → `pinch` from a URDF document.
    pub fn from_urdf(text: &str) -> Result<Self, Error> {
        let robot = urdf_rs::read_from_string(text).map_err(|e| Error::RobotDescription(e.to_string()))?;
        let find_link = |name: &str| robot.links.iter().find(|l| l.name == name);
        let mut links = Vec::new();
        let mut limits = Vec::new();
        let mut name = "right_arm_base_link".to_owned();
        let mut origin = Isometry3::identity();
        let mut joint = None;
        loop {
            let urdf_link = find_link(&name).ok_or_else(|| Error::RobotDescription(format!("no link `{name}`")))?;
            let collisions = urdf_link
                .collision
                .iter()
                .filter_map(|c| {
                    let shape = match c.geometry {
                        urdf_rs::Geometry::Sphere { radius } => Primitive::Sphere { radius },
                        urdf_rs::Geometry::Cylinder { radius, length } => Primitive::Cylinder { radius, length },
                        _ => return None,
                    };
                    Some((iso(&c.origin), shape))
                })
                .collect();
            let [cx, cy, cz] = *urdf_link.inertial.origin.xyz;
            links.push(Link {
                name: name.clone(),
                origin,
                joint,
                mass: urdf_link.inertial.mass.value,
                com: Vector3::new(cx, cy, cz),
                collisions,
            });
            if name == "pinch" {
                break;
            }
            let next =
                robot.joints.iter().find(|j| j.parent.link == name).ok_or_else(|| {
                    Error::RobotDescription(format!("the chain ends at `{name}` before the pinch point"))
                })?;
            origin = iso(&next.origin);
            joint = match next.joint_type {
                urdf_rs::JointType::Revolute => {
                    let [x, y, z] = *next.axis.xyz;
                    limits.push(JointLimits {
                        lower: next.limit.lower,
                        upper: next.limit.upper,
                        velocity: next.limit.velocity,
                    });
                    Some((limits.len() - 1, Unit::new_normalize(Vector3::new(x, y, z))))
                }
                urdf_rs::JointType::Fixed => None,
                ref other => return Err(Error::RobotDescription(format!("joint `{}` is {other:?}", next.name))),
            };
            name.clone_from(&next.child.link);
        }
        let count = limits.len();
        let limits: [JointLimits; JOINTS] = limits
            .try_into()
            .map_err(|_| Error::RobotDescription(format!("expected {JOINTS} revolute joints, found {count}")))?;
        let index = |n: &str| {
            links.iter().position(|l| l.name == n).ok_or_else(|| Error::RobotDescription(format!("no link `{n}`")))
        };
        Ok(Self { sensor_link: index("ft300_sensor")?, pinch_link: index("pinch")?, links, limits })
    }

    /// World poses of every link at joint angles `q`, written into `out` (one per link).
    pub fn link_poses(&self, q: &[f64; JOINTS], out: &mut [Isometry3<f64>]) {
        let mut parent = Isometry3::identity();
        for (link, pose) in self.links.iter().zip(out.iter_mut()) {
            let mut p = parent * link.origin;
            if let Some((j, axis)) = link.joint {
                p *= UnitQuaternion::from_axis_angle(&axis, q[j]);
            }
            *pose = p;
            parent = p;
        }
    }

    /// Joint torques that hold the arm against gravity and against `force` and `torque` (the load,
    /// world frame, N and N·m) applied at the sensor frame's origin.
    pub fn joint_torques(
        &self,
        poses: &[Isometry3<f64>],
        force: &Vector3<f64>,
        torque: &Vector3<f64>,
    ) -> [f64; JOINTS] {
        let gravity = Vector3::new(0.0, 0.0, -9.81);
        let load = self.load_torques(poses, force, torque);
        let mut tau = [0.0; JOINTS];
        for (i, link) in self.links.iter().enumerate() {
            let Some((j, axis)) = link.joint else { continue };
            let z = poses[i].rotation * axis.into_inner();
            let o = poses[i].translation.vector;
            // Gravity of the links from this one out to the sensor; everything past the sensor is
            // the tool, whose weight arrives through the measured load.
            let mut moment = Vector3::zeros();
            for (k, other) in self.links.iter().enumerate().take(self.sensor_link + 1).skip(i) {
                let c = poses[k] * nalgebra::Point3::from(other.com);
                moment += (c.coords - o).cross(&(gravity * other.mass));
            }
            tau[j] = -z.dot(&moment) - load[j];
        }
        tau
    }

    /// The torque about each joint's axis of `force` and `torque` (world frame, N and N·m)
    /// applied at the sensor frame's origin: the wrist load mapped through the Jacobian.
    pub fn load_torques(&self, poses: &[Isometry3<f64>], force: &Vector3<f64>, torque: &Vector3<f64>) -> [f64; JOINTS] {
        let sensor = poses[self.sensor_link].translation.vector;
        let mut tau = [0.0; JOINTS];
        for (link, pose) in self.links.iter().zip(poses).take(self.sensor_link + 1) {
            if let Some((j, axis)) = link.joint {
                let z = pose.rotation * axis.into_inner();
                tau[j] = z.dot(&((sensor - pose.translation.vector).cross(force) + torque));
            }
        }
        tau
    }
}

/// The joints' deflections from their commanded angles under the wrist load, when the arm is
/// compliant ([`JointCompliance`]): per joint, inertia × deflection'' = load torque − stiffness ×
/// deflection − damping × deflection'. Integrated implicitly, so any stiffness is stable at any
/// step; the load is the one the last physics step measured.
#[derive(Debug, Clone, PartialEq)]
pub struct JointSprings {
    compliance: JointCompliance,
    /// Actual minus commanded angle, rad.
    pub deflection: [f64; JOINTS],
    /// Its rate, rad/s.
    pub rate: [f64; JOINTS],
}

impl JointSprings {
    /// Springs at rest.
    pub fn new(compliance: JointCompliance) -> Self {
        Self { compliance, deflection: [0.0; JOINTS], rate: [0.0; JOINTS] }
    }

    /// Advances the deflections by `dt` under `load` (torque about each joint, N·m).
    pub fn step(&mut self, load: &[f64; JOINTS], dt: f64) {
        let c = &self.compliance;
        let joints = self.rate.iter_mut().zip(&mut self.deflection).zip(load);
        for (j, ((rate, deflection), load)) in joints.enumerate() {
            let (k, d, m) = (c.stiffness[j], c.damping[j], c.inertia[j]);
            *rate = (*rate + dt / m * (load - k * *deflection)) / (1.0 + dt * d / m + dt * dt * k / m);
            *deflection += dt * *rate;
        }
    }
}

/// The drives of the seven joints: velocity tracking with acceleration, velocity and position
/// limits.
#[derive(Debug, Clone, PartialEq)]
pub struct JointDrives {
    /// Joint angles, rad.
    pub position: [f64; JOINTS],
    /// Joint velocities, rad/s.
    pub velocity: [f64; JOINTS],
    /// Commanded velocities, rad/s.
    pub command: [f64; JOINTS],
    /// Whether the drives track the command or hold still.
    pub mode: CommandMode,
    /// Largest acceleration, rad/s².
    pub max_acceleration: f64,
    limits: [JointLimits; JOINTS],
}

impl JointDrives {
    /// Drives at rest at `position`.
    pub fn new(limits: [JointLimits; JOINTS], position: [f64; JOINTS], max_acceleration: f64) -> Self {
        Self {
            position,
            velocity: [0.0; JOINTS],
            command: [0.0; JOINTS],
            mode: CommandMode::Hold,
            max_acceleration,
            limits,
        }
    }

    /// The velocity joint `j` is driven towards, rad/s.
    fn target(&self, j: usize) -> f64 {
        match self.mode {
            CommandMode::Velocity => self.command[j].clamp(-self.limits[j].velocity, self.limits[j].velocity),
            CommandMode::Hold => 0.0,
        }
    }

    /// Whether every joint keeps its velocity for the next `duration` (s): it runs at its target
    /// and reaches no position limit.
    pub fn steady_for(&self, duration: f64) -> bool {
        (0..JOINTS).all(|j| {
            let lim = &self.limits[j];
            let v = self.velocity[j];
            let q = self.position[j] + v * duration;
            v == self.target(j) && (v == 0.0 || (lim.lower < q && q < lim.upper))
        })
    }

    /// Advances the drives by `dt`.
    pub fn step(&mut self, dt: f64) {
        let dv_max = self.max_acceleration * dt;
        for j in 0..JOINTS {
            let lim = &self.limits[j];
            let target = self.target(j);
            let v = self.velocity[j] + (target - self.velocity[j]).clamp(-dv_max, dv_max);
            let q = self.position[j] + v * dt;
            (self.position[j], self.velocity[j]) = if q > lim.upper {
                (lim.upper, 0.0)
            } else if q < lim.lower {
                (lim.lower, 0.0)
            } else {
                (q, v)
            };
        }
    }

    /// Whether joint `j` sits at a position limit.
    pub fn at_limit(&self, j: usize) -> bool {
        let lim = &self.limits[j];
        self.position[j] <= lim.lower || self.position[j] >= lim.upper
    }
}
