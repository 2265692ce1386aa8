//! The safety monitor: wrench limits, the action watchdog, bus staleness and the output check.

use nalgebra::Vector3;
use protocol::can::Node;
use protocol::link::FaultSource;

use crate::bus_state::{BusSnapshot, state_nodes};
use crate::config::{Aabb, SafetyConfig};
use crate::ik::IkLimits;
use crate::robot::{JOINTS, Joints};

/// What the bus state allows this tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BusVerdict {
    /// Every node delivered fresh state.
    Fresh,
    /// Some node is missing this tick: hold zero velocity.
    Hold(Node),
    /// Stop: a node is stale for too long, reported a fault, or sent an emergency.
    Fault(FaultSource),
}

/// Counts consecutive misses and checks limits; one per controller.
#[derive(Debug, Clone)]
pub struct SafetyMonitor {
    config: SafetyConfig,
    missed_actions: u32,
    stale: [u32; Node::STATE_NODES],
}

impl SafetyMonitor {
    /// A monitor with nothing counted.
    pub fn new(config: SafetyConfig) -> Self {
        Self { config, missed_actions: 0, stale: [0; Node::STATE_NODES] }
    }

    /// Forgets the counts (a new episode).
    pub fn reset(&mut self) {
        self.missed_actions = 0;
        self.stale = [0; Node::STATE_NODES];
    }

    /// Judges this tick's bus state.
    pub fn check_bus(&mut self, bus: &BusSnapshot) -> BusVerdict {
        if let Some((node, _)) = bus.emergency {
            return BusVerdict::Fault(FaultSource::NodeEmergency(node.id()));
        }
        let faulted = bus
            .joints
            .iter()
            .enumerate()
            .find(|(_, j)| j.status.fault)
            .map(|(i, _)| i as u8 + 1)
            .or(bus.gripper.fault.then_some(Node::Gripper.id()))
            .or(bus.wrist_status.fault.then_some(Node::WristSensor.id()));
        if let Some(id) = faulted {
            return BusVerdict::Fault(FaultSource::NodeEmergency(id));
        }
        let mut first_missing = None;
        for node in state_nodes() {
            let slot = node.state_slot().unwrap_or(0);
            if bus.is_fresh(node) {
                self.stale[slot] = 0;
                continue;
            }
            self.stale[slot] += 1;
            if self.stale[slot] >= self.config.stale_ticks {
                return BusVerdict::Fault(FaultSource::StaleNode(node.id()));
            }
            first_missing.get_or_insert(node);
        }
        first_missing.map_or(BusVerdict::Fresh, BusVerdict::Hold)
    }

    /// Whether any principal axis of the wrist force or torque is beyond its limit.
    pub fn wrench_exceeded(&self, force: &[f64; 3], torque: &[f64; 3]) -> bool {
        force.iter().any(|f| f.abs() > self.config.force_limit)
            || torque.iter().any(|m| m.abs() > self.config.torque_limit)
    }

    /// Records a tick without a valid action; true when the watchdog must end the episode.
    pub fn action_missed(&mut self) -> bool {
        self.missed_actions += 1;
        self.missed_actions >= self.config.watchdog_ticks
    }

    /// Records a tick with a valid action.
    pub fn action_received(&mut self) {
        self.missed_actions = 0;
    }
}

/// What the output check needs to know about the tick.
#[derive(Debug, Clone, Copy)]
pub struct OutputContext<'a> {
    /// Measured joint positions.
    pub q: &'a Joints,
    /// Joint limits and period.
    pub limits: &'a IkLimits,
    /// Pinch-point linear Jacobian rows (the top half of the Jacobian, world frame).
    pub linear_jacobian: &'a LinearJacobian,
    /// Pinch point, world frame.
    pub pinch: &'a Vector3<f64>,
    /// Workspace box.
    pub workspace: &'a Aabb,
}

/// The linear rows of the pinch Jacobian.
pub type LinearJacobian = nalgebra::SMatrix<f64, 3, JOINTS>;

/// Allowed overshoot of the output check over the QP's own bounds (solver tolerance).
const TOLERANCE: f64 = 1e-6;

/// Re-checks the joint velocities against the hard limits, independently of how they were found.
/// Returns the velocities to send (clamped where needed) and whether anything was clamped.
pub fn check_output(qdot: Joints, ctx: &OutputContext<'_>) -> (Joints, bool) {
    let lim = ctx.limits;
    let mut out = qdot;
    let mut clamped = false;
    if out.iter().any(|v| !v.is_finite()) {
        return (Joints::zeros(), true);
    }
    // Velocity limits: scale the whole vector, keeping the direction of motion.
    let ratio = (0..JOINTS).map(|i| out[i].abs() / lim.qdot_max[i]).fold(0.0, f64::max);
    if ratio > 1.0 + TOLERANCE {
        out /= ratio;
        clamped = true;
    }
    // Hard position limits one tick ahead: stop any joint that would cross one.
    for i in 0..JOINTS {
        let next = ctx.q[i] + out[i] * lim.dt;
        if (next > lim.q_max[i] && out[i] > 0.0) || (next < lim.q_min[i] && out[i] < 0.0) {
            out[i] = 0.0;
            clamped = true;
        }
    }
    // Workspace: if the pinch point would leave the box (or move further out), hold still.
    let next = ctx.pinch + ctx.linear_jacobian * out * lim.dt;
    let step = next - ctx.pinch;
    let leaves = (0..3).any(|a| {
        (next[a] > ctx.workspace.max[a] + TOLERANCE && step[a] > 0.0)
            || (next[a] < ctx.workspace.min[a] - TOLERANCE && step[a] < 0.0)
    });
    if leaves {
        return (Joints::zeros(), true);
    }
    (out, clamped)
}
