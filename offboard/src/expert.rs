//! The scripted expert: solves the task from the observation alone, through the same 5-D action
//! as a learner.
//!
//! Reach above the peg → descend → close → lift → read the tip's orientation from the peg pose.
//! If it is wrong, reorient without rolling the wrist: carry the peg over a slope with its long
//! axis along the slope, release it so it tumbles about that axis, and start again. If it is
//! right: turn the peg tip-first towards the hole, line the tip up in front of the hole, insert
//! along the hole axis, hold.

use nalgebra::{Point3, Vector3};
use protocol::link::{Action, EpisodeStart, Observation, ObservationMsg};
use sim_target::truth::{TipOrientation, tip_orientation};

use crate::policy::Policy;
use crate::pose::{isometry, position as point, rotation};
use crate::rewards::{TaskGeometry, tip_point};

/// Where things are in the cell, as the expert knows them (the task's fixed geometry).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExpertGeometry {
    /// The rewards' geometry (hole, tip offset).
    pub task: TaskGeometry,
    /// The hole's entrance centre.
    pub hole_entrance: Point3<f64>,
    /// Where to release a peg for reorientation: a point on the slope's surface.
    pub drop_point: Point3<f64>,
    /// Heading of the slope's contour line there (the peg's axis is put along it), rad.
    pub drop_heading: f64,
    /// Centre of the basket floor's top face.
    pub floor: Point3<f64>,
    /// Half-size of the flat floor, m; the 45° slopes rise beyond it.
    pub floor_half_size: f64,
    /// Distance from the handle's centre to the peg's centre of mass, towards the tip, m.
    pub com_offset: f64,
}

impl ExpertGeometry {
    /// The geometry of the simulated cell: drops on the slope nearest the robot (−x side).
    pub fn of_cell(config: &sim_target::CellConfig) -> Self {
        let layout = &config.layout;
        let floor = Point3::from(layout.basket_floor);
        let rise = layout.slope_height / 2.0;
        Self {
            task: TaskGeometry::of_cell(config),
            hole_entrance: Point3::from(layout.hole_entrance),
            drop_point: floor + Vector3::new(-(layout.basket_half_size + rise), 0.0, rise),
            drop_heading: std::f64::consts::FRAC_PI_2,
            floor,
            floor_half_size: layout.basket_half_size,
            com_offset: f64::from(sim_target::geometry::peg_center_of_mass()) / 1000.0,
        }
    }
}

/// Tuning of the expert's motions.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExpertConfig {
    /// Travel speed, m/s (the controller allows 0.05).
    pub speed: f64,
    /// Insertion speed, m/s.
    pub insert_speed: f64,
    /// Height of the pinch point above the peg's centre when grasping, m.
    pub grasp_height: f64,
    /// Height above the grasp at which the gripper turns and opens before descending, m.
    pub hover: f64,
    /// Lowest pinch height (the fingertips stay off the floor), m.
    pub min_pinch_height: f64,
    /// Height to carry the peg at, m (pinch point).
    pub carry_height: f64,
    /// Height of the peg's bottom above the slope when released, m.
    pub drop_height: f64,
    /// Distance in front of the hole where the tip is lined up, m.
    pub standoff: f64,
    /// Gain from position error to velocity, 1/s.
    pub position_gain: f64,
    /// Gain from yaw error to yaw rate, 1/s.
    pub yaw_gain: f64,
    /// Largest yaw rate, rad/s.
    pub max_yaw_rate: f64,
    /// Finger speed when opening or closing, rad/s.
    pub finger_speed: f64,
    /// Reorient a wrong peg (false: try to insert it anyway, to exercise the wrench limit).
    pub reorient: bool,
    /// Wrist force at which an insertion is abandoned as blocked, N (∞: push on).
    pub blocked_force: f64,
    /// Finger angle to open to before grasping, rad: 0.52 opens 30 mm, enough for the 20 mm
    /// handle and narrow enough that the fingers stay off the slopes near the floor's edge.
    pub open_angle: f64,
}

impl Default for ExpertConfig {
    fn default() -> Self {
        Self {
            speed: 0.05,
            insert_speed: 0.015,
            grasp_height: 0.012,
            hover: 0.015,
            min_pinch_height: 0.092,
            carry_height: 0.205,
            drop_height: 0.025,
            standoff: 0.012,
            position_gain: 5.0,
            yaw_gain: 3.0,
            max_yaw_rate: 1.0,
            finger_speed: 1.4,
            open_angle: 0.52,
            reorient: true,
            blocked_force: 10.0,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Phase {
    /// Open and hover above the peg, yaw across it.
    Approach,
    /// Go down to grasp height.
    Descend,
    /// Close until the gripper detects the peg.
    Close,
    /// Lift to carry height (tip right).
    Lift,
    /// Carry to release height over the slope, axis along its contour (tip wrong).
    ToSlope,
    /// Open just enough to let go, then go up.
    Release,
    /// Turn tip-first towards the hole and line up in front of it.
    LineUp,
    /// Push along the hole axis.
    Insert,
    /// Stay inserted.
    Hold,
}

/// The scripted expert.
pub struct ScriptedExpert {
    geometry: ExpertGeometry,
    config: ExpertConfig,
    phase: Phase,
    ticks_in_phase: u32,
    reorientations: u32,
    /// The gripper's yaw target in the current phase, rad (unwrapped).
    yaw_target: Option<f64>,
    /// The gripper's yaw, unwrapped across ticks.
    yaw: Option<f64>,
    /// Finger angle when the release started.
    release_from: Option<f64>,
    /// The peg's position in the previous observation.
    last_peg: Option<Point3<f64>>,
}

/// Wraps an angle into (−π, π].
fn wrap(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    let w = a.rem_euclid(t);
    if w > std::f64::consts::PI { w - t } else { w }
}

/// The heading (angle in the world x–y plane) of a vector.
fn heading(v: &Vector3<f64>) -> f64 {
    v.y.atan2(v.x)
}

impl ScriptedExpert {
    /// An expert for the given cell.
    pub fn new(geometry: ExpertGeometry, config: ExpertConfig) -> Self {
        Self {
            geometry,
            config,
            phase: Phase::Approach,
            ticks_in_phase: 0,
            reorientations: 0,
            yaw_target: None,
            yaw: None,
            release_from: None,
            last_peg: None,
        }
    }

    fn enter(&mut self, phase: Phase) {
        self.phase = phase;
        self.ticks_in_phase = 0;
        self.yaw_target = None;
    }

    /// The gripper's yaw (its x axis's heading), unwrapped so it never jumps by 2π.
    fn track_yaw(&mut self, obs: &Observation) -> f64 {
        let raw = heading(&(rotation(&obs.pinch_pose) * Vector3::x()));
        let yaw = match self.yaw {
            Some(previous) => previous + wrap(raw - previous),
            None => raw,
        };
        self.yaw = Some(yaw);
        yaw
    }

    /// Joint 6 turns the gripper: yaw rate +ω turns it by −ω. Keeps a yaw target reachable.
    fn reachable(yaw_now: f64, candidate: f64, joint6: f64) -> bool {
        let j6 = joint6 - (candidate - yaw_now);
        (-4.5..=4.5).contains(&j6)
    }

    /// The yaw (of the candidates `base + k·period`) closest to now that joint 6 can reach.
    fn choose_yaw(&self, yaw_now: f64, base: f64, period: f64, joint6: f64) -> f64 {
        let mut diff = (base - yaw_now).rem_euclid(period);
        if diff > period / 2.0 {
            diff -= period;
        }
        let nearest = yaw_now + diff;
        let mut options: Vec<f64> = (-3..=3).map(|k| nearest + f64::from(k) * period).collect();
        options.sort_by(|a, b| (a - yaw_now).abs().total_cmp(&(b - yaw_now).abs()));
        options.into_iter().find(|&y| Self::reachable(yaw_now, y, joint6)).unwrap_or(yaw_now)
    }

    /// Velocity towards `target` at up to `speed`, and whether it is within `tolerance`.
    fn towards(&self, obs: &Observation, target: Point3<f64>, speed: f64, tolerance: f64) -> (Vector3<f64>, bool) {
        let error = target - point(&obs.pinch_pose);
        let v = (error * self.config.position_gain).cap_magnitude(speed);
        (v, error.norm() < tolerance)
    }

    fn yaw_rate(&self, yaw_now: f64) -> (f64, bool) {
        let Some(target) = self.yaw_target else { return (0.0, true) };
        let error = target - yaw_now;
        ((error * self.config.yaw_gain).clamp(-self.config.max_yaw_rate, self.config.max_yaw_rate), error.abs() < 0.02)
    }

    /// Where to grasp: above the peg's centre of mass.
    fn grasp_point(&self, obs: &Observation) -> Point3<f64> {
        let peg = point(&obs.peg_pose);
        peg + rotation(&obs.peg_pose) * Vector3::x() * self.geometry.com_offset
    }

    fn act_on(&mut self, obs: &Observation) -> Action {
        self.ticks_in_phase += 1;
        let c = self.config;
        let yaw_now = self.track_yaw(obs);
        let joint6 = f64::from(obs.joint_position[6]);
        let peg_axis = rotation(&obs.peg_pose) * Vector3::x();
        let pinch = point(&obs.pinch_pose);
        let peg = point(&obs.peg_pose);
        let settled = self.last_peg.is_some_and(|last| (peg - last).norm() < 0.0003);
        self.last_peg = Some(peg);
        let squeeze = 0.2;
        let (velocity, fingers) = match self.phase {
            Phase::Approach => {
                let target = self
                    .yaw_target
                    .unwrap_or_else(|| self.choose_yaw(yaw_now, heading(&peg_axis), std::f64::consts::PI, joint6));
                self.yaw_target = Some(target);
                let g = self.grasp_point(obs);
                let above = Point3::new(g.x, g.y, self.grasp_height(obs, &g) + c.hover);
                let (v, arrived) = self.towards(obs, above, c.speed, 0.003);
                let (_, yaw_done) = self.yaw_rate(yaw_now);
                if settled && arrived && yaw_done && (f64::from(obs.finger_angle) - c.open_angle).abs() < 0.03 {
                    self.enter_keeping_yaw(Phase::Descend);
                } else if !settled {
                    // Aim afresh once the peg has come to rest.
                    self.yaw_target = None;
                }
                (v, self.open_fingers(obs))
            }
            Phase::Descend => {
                let g = self.grasp_point(obs);
                let target = Point3::new(g.x, g.y, self.grasp_height(obs, &g));
                let (v, arrived) = self.towards(obs, target, c.speed, 0.0015);
                if arrived {
                    self.enter(Phase::Close);
                }
                (v, self.open_fingers(obs))
            }
            Phase::Close => {
                if obs.grasp && self.ticks_in_phase > 2 {
                    let right = !c.reorient || tip_orientation(&isometry(&obs.peg_pose)) == TipOrientation::Right;
                    self.enter(if right { Phase::Lift } else { Phase::ToSlope });
                } else if self.ticks_in_phase > 30 {
                    self.enter(Phase::Approach);
                }
                (Vector3::zeros(), c.finger_speed)
            }
            Phase::Lift => {
                let (v, arrived) = self.towards(obs, Point3::new(pinch.x, pinch.y, c.carry_height), c.speed, 0.01);
                if !obs.grasp && self.ticks_in_phase > 5 {
                    self.enter(Phase::Approach);
                } else if arrived {
                    // Check again off the floor: a peg grasped against the floor's edge may have
                    // settled onto another face.
                    let right = !c.reorient || tip_orientation(&isometry(&obs.peg_pose)) == TipOrientation::Right;
                    self.enter(if right { Phase::LineUp } else { Phase::ToSlope });
                }
                (v, squeeze)
            }
            Phase::ToSlope => {
                // Peg axis along the slope's contour (either way round), lifted clear of the floor
                // before moving across.
                let target = self.yaw_target.unwrap_or_else(|| {
                    let offset = wrap(heading(&peg_axis) - yaw_now);
                    self.choose_yaw(yaw_now, self.geometry.drop_heading - offset, std::f64::consts::PI, joint6)
                });
                self.yaw_target = Some(target);
                let release = self
                    .pinch_for_peg_at(obs, self.geometry.drop_point + Vector3::new(0.0, 0.0, 0.0101 + c.drop_height));
                let clear = point(&obs.peg_pose).z > self.geometry.floor.z + 0.03;
                let goal = if clear { release } else { Point3::new(pinch.x, pinch.y, release.z) };
                let (v, arrived) = self.towards(obs, goal, c.speed, 0.002);
                let (_, yaw_done) = self.yaw_rate(yaw_now);
                if !obs.grasp && self.ticks_in_phase > 5 {
                    self.enter(Phase::Approach);
                } else if clear && arrived && yaw_done {
                    self.enter_keeping_yaw(Phase::Release);
                }
                (v, squeeze)
            }
            Phase::Release => {
                // Open just enough to let go: wide open, the uphill finger would dig into the slope.
                let grasped = *self.release_from.get_or_insert(f64::from(obs.finger_angle));
                let target = grasped - 0.08;
                let fingers = ((target - f64::from(obs.finger_angle)) * 10.0).clamp(-c.finger_speed, c.finger_speed);
                if self.ticks_in_phase > 10 {
                    self.reorientations += 1;
                    self.release_from = None;
                    self.enter(Phase::Approach);
                }
                let rise = if self.ticks_in_phase > 5 { Vector3::new(0.0, 0.0, c.speed) } else { Vector3::zeros() };
                (rise, fingers)
            }
            Phase::LineUp => {
                // Tip first: the peg's axis along the insertion direction. Turn while heading for a
                // point well in front of the hole, then bring the tip in front of it.
                let target = self.yaw_target.unwrap_or_else(|| {
                    let turn = wrap(heading(&self.geometry.task.insertion_axis) - heading(&peg_axis));
                    self.choose_yaw(yaw_now, yaw_now + turn, std::f64::consts::TAU, joint6)
                });
                self.yaw_target = Some(target);
                let (_, yaw_done) = self.yaw_rate(yaw_now);
                let goal = self.hole_axis_point(-c.standoff);
                let tip = tip_point(&obs.peg_pose, &self.geometry.task);
                let lined_up = pinch + (goal - tip);
                let (v, arrived) = if yaw_done {
                    self.towards(obs, lined_up, c.speed, 0.0008)
                } else {
                    let waypoint = Point3::new(lined_up.x, lined_up.y.min(goal.y - 0.10), c.carry_height);
                    self.towards(obs, waypoint, c.speed, 0.0)
                };
                if !obs.grasp {
                    self.enter(Phase::Approach);
                } else if yaw_done && arrived {
                    self.enter_keeping_yaw(Phase::Insert);
                }
                (v, squeeze)
            }
            Phase::Insert => {
                // Along the hole axis at the insertion speed; across it, a stiff correction, and no
                // further in while the tip is more than half the clearance off the axis.
                let axis = self.geometry.task.insertion_axis;
                let tip = tip_point(&obs.peg_pose, &self.geometry.task);
                let depth = (tip - self.geometry.hole_entrance).dot(&axis);
                let off_axis =
                    (self.geometry.hole_entrance - tip) - axis * (self.geometry.hole_entrance - tip).dot(&axis);
                let target_depth = (self.geometry.task.hole_target - self.geometry.hole_entrance).norm();
                let aligned = off_axis.norm() < 0.0005 || depth > 0.003;
                let forward = if aligned {
                    ((target_depth - depth) * c.position_gain).clamp(-c.insert_speed, c.insert_speed)
                } else {
                    0.0
                };
                let v = (off_axis * c.position_gain * 2.0).cap_magnitude(c.speed) + axis * forward;
                let pushing_hard = obs.wrist_force.iter().any(|f| f64::from(f.abs()) > c.blocked_force);
                if pushing_hard || !obs.grasp {
                    // Blocked or dropped: reorient (the star must be off) or start over.
                    self.enter(if obs.grasp { Phase::ToSlope } else { Phase::Approach });
                } else if (target_depth - depth).abs() < 0.0015 {
                    self.enter_keeping_yaw(Phase::Hold);
                }
                (v, squeeze)
            }
            Phase::Hold => {
                let target_depth = (self.geometry.task.hole_target - self.geometry.hole_entrance).norm();
                let tip = tip_point(&obs.peg_pose, &self.geometry.task);
                let (v, _) = self.towards(obs, pinch + (self.hole_axis_point(target_depth) - tip), c.insert_speed, 0.0);
                (v * 0.5, squeeze)
            }
        };
        let (yaw_rate, _) = self.yaw_rate(yaw_now);
        let v = velocity.map(|x| x as f32);
        Action { linear_velocity: [v.x, v.y, v.z], yaw_rate: yaw_rate as f32, finger_velocity: fingers as f32 }
    }

    fn enter_keeping_yaw(&mut self, phase: Phase) {
        let keep = self.yaw_target;
        self.enter(phase);
        self.yaw_target = keep;
    }

    /// Pinch height for grasping at `g`: above the peg's centre, off the floor and the slopes.
    fn grasp_height(&self, obs: &Observation, g: &Point3<f64>) -> f64 {
        let c = &self.config;
        (g.z + c.grasp_height).max(c.min_pinch_height).max(self.clear_of_slopes(obs, g))
    }

    /// The lowest pinch height at `at` that keeps the open fingers' tips 2 mm above the floor or
    /// the slopes beyond its edge (a peg lying against the edge is grasped higher).
    fn clear_of_slopes(&self, obs: &Observation, at: &Point3<f64>) -> f64 {
        let closing_axis = rotation(&obs.pinch_pose) * Vector3::y();
        let opening = sim_target::gripper::opening_of_angle(self.config.open_angle);
        let reach = opening / 2.0 + 0.008;
        let g = &self.geometry;
        let surface = |p: Point3<f64>| {
            let beyond = ((p.x - g.floor.x).abs() - g.floor_half_size).max((p.y - g.floor.y).abs() - g.floor_half_size);
            g.floor.z + beyond.max(0.0)
        };
        let highest =
            [-1.0, 1.0].map(|side| surface(at + closing_axis * (side * reach))).into_iter().fold(f64::MIN, f64::max);
        highest + 0.002 + 0.01875
    }

    /// Finger velocity that opens the fingers to the grasping width.
    fn open_fingers(&self, obs: &Observation) -> f64 {
        let c = &self.config;
        ((c.open_angle - f64::from(obs.finger_angle)) * 10.0).clamp(-c.finger_speed, c.finger_speed)
    }

    /// The point on the hole axis at `depth` past the entrance (negative: in front of it).
    fn hole_axis_point(&self, depth: f64) -> Point3<f64> {
        self.geometry.hole_entrance + self.geometry.task.insertion_axis * depth
    }

    /// The pinch position that puts the peg's handle centre at `peg_target`, keeping the grasp.
    fn pinch_for_peg_at(&self, obs: &Observation, peg_target: Point3<f64>) -> Point3<f64> {
        point(&obs.pinch_pose) + (peg_target - point(&obs.peg_pose))
    }
}

impl Policy for ScriptedExpert {
    fn begin_episode(&mut self, _start: &EpisodeStart) {
        self.reorientations = 0;
        self.yaw = None;
        self.release_from = None;
        self.last_peg = None;
        self.enter(Phase::Approach);
    }

    fn act(&mut self, obs: &ObservationMsg) -> Option<Action> {
        Some(self.act_on(&obs.observation))
    }

    fn reorientations(&self) -> u32 {
        self.reorientations
    }
}
