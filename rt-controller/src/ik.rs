//! Differential inverse kinematics as a QP (clarabel), with a damped-least-squares fallback.
//!
//! Variables: the 7 joint velocities q̇. Problem:
//!
//! ```text
//! minimise   ‖J q̇ − v_des‖²_W + λ ‖q̇ − q̇_posture‖²
//! subject to lower ≤ q̇ ≤ upper                         (velocity limits ∩ position limits one tick ahead)
//!            ws_min ≤ p + J_v q̇ · dt / γ ≤ ws_max     (workspace box of the pinch point)
//! ```
//!
//! In clarabel's form `½ xᵀPx + qᵀx` s.t. `Ax + s = b, s ≥ 0`: `P = JᵀWJ + λI`,
//! `q = −(JᵀW v_des + λ q̇_posture)`, and `A` stacks `I`, `−I`, `J_v`, `−J_v`. The solver is built
//! once; every tick overwrites the values of P, q, A and b in place (same sparsity) and solves.
//! `A` must be updated too because the workspace rows carry the Jacobian.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
};
use nalgebra::{Matrix6, SMatrix, Vector3, Vector6};

use crate::Error;
use crate::config::IkConfig;
use crate::robot::{JOINTS, Joints, Kinematics};
use crate::rt_heap;

type Matrix7 = SMatrix<f64, JOINTS, JOINTS>;

/// Rows of the constraint matrix: 7 upper, 7 lower joint bounds, 3 upper, 3 lower workspace bounds.
const ROWS: usize = 2 * JOINTS + 6;
/// The objective is multiplied by this before it goes to the solver (the optimum is unchanged):
/// at 5 cm/s the unscaled objective is ~1e-4, so the solver's absolute tolerances would leave
/// micro-rad/s errors; scaled to order one they vanish, without the cost of tighter tolerances.
const OBJECTIVE_SCALE: f64 = 1e3;
/// Stored entries of P's upper triangle.
const P_NNZ: usize = JOINTS * (JOINTS + 1) / 2;
/// Stored entries of A: per column ±1 and six Jacobian entries.
const A_NNZ: usize = JOINTS * 8;

/// What the IK is asked to do in one tick.
#[derive(Debug, Clone, Copy)]
pub struct IkRequest<'a> {
    /// Kinematics at the measured joint positions.
    pub kinematics: &'a Kinematics,
    /// Measured joint positions.
    pub q: &'a Joints,
    /// Desired pinch twist: linear (m/s) then angular (rad/s) velocity, world frame.
    pub twist: Vector6<f64>,
}

/// How the joint velocities were found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum IkStatus {
    /// The QP solved (or almost solved) in this many iterations.
    Qp {
        /// Interior-point iterations.
        iterations: u32,
    },
    /// The QP failed with this status; the clamped damped-least-squares solution was used.
    Fallback(SolverStatus),
}

/// The joint velocities for one tick and how they were found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkSolution {
    /// Joint velocities, rad/s.
    pub qdot: Joints,
    /// QP or fallback.
    pub status: IkStatus,
}

/// Per-joint velocity bounds for one tick: velocity limits intersected with the position limits
/// (minus the margin) reachable in one tick at the approach fraction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointBounds {
    /// Lower bounds, rad/s.
    pub lower: Joints,
    /// Upper bounds, rad/s.
    pub upper: Joints,
}

/// The tick's fixed quantities the IK needs from the robot model and configuration.
#[derive(Debug, Clone)]
pub struct IkLimits {
    /// Position limits, rad.
    pub q_min: Joints,
    /// Position limits, rad.
    pub q_max: Joints,
    /// Velocity limits (already scaled), rad/s.
    pub qdot_max: Joints,
    /// Control period, s.
    pub dt: f64,
}

impl JointBounds {
    /// The bounds at joint positions `q`; always `lower ≤ upper`, even past a limit.
    pub fn new(limits: &IkLimits, config: &IkConfig, q: &Joints) -> Self {
        let k = config.limit_approach / limits.dt;
        let m = config.joint_margin;
        let mut lower = Joints::zeros();
        let mut upper = Joints::zeros();
        for i in 0..JOINTS {
            let v = limits.qdot_max[i];
            let up = (k * (limits.q_max[i] - m - q[i])).min(v).max(-v);
            let lo = (k * (limits.q_min[i] + m - q[i])).max(-v).min(v);
            lower[i] = lo.min(up);
            upper[i] = up;
        }
        Self { lower, upper }
    }
}

/// The QP differential-IK solver, built once, updated in place each tick.
pub struct QpIk {
    solver: DefaultSolver<f64>,
    config: IkConfig,
    limits: IkLimits,
    weights: Vector6<f64>,
    // Update buffers, allocated once: clarabel's update API takes `Vec`s (no allocation per use).
    p_values: Vec<f64>,
    a_values: Vec<f64>,
    q_vector: Vec<f64>,
    b_vector: Vec<f64>,
}

fn settings(config: &IkConfig) -> Result<DefaultSettings<f64>, Error> {
    DefaultSettingsBuilder::default()
        .verbose(false)
        .presolve_enable(false)
        .input_sparse_dropzeros(false)
        .max_iter(config.max_iterations)
        .iterative_refinement_enable(false)
        .equilibrate_enable(false)
        .build()
        .map_err(|e| Error::Solver(e.to_string()))
}

impl QpIk {
    /// Builds the solver with the problem's fixed sparsity.
    pub fn new(config: &IkConfig, limits: IkLimits) -> Result<Self, Error> {
        // P: dense upper triangle, column by column.
        let mut colptr = vec![0usize];
        let mut rowval = Vec::with_capacity(P_NNZ);
        for j in 0..JOINTS {
            rowval.extend(0..=j);
            colptr.push(rowval.len());
        }
        let p_init: Vec<f64> = (0..JOINTS).flat_map(|j| (0..=j).map(move |i| if i == j { 1.0 } else { 0.0 })).collect();
        let p = CscMatrix::new(JOINTS, JOINTS, colptr, rowval, p_init);
        // A: column j holds +1 (row j), −1 (row 7+j), J_v (rows 14–16), −J_v (rows 17–19).
        let mut colptr = vec![0usize];
        let mut rowval = Vec::with_capacity(A_NNZ);
        let mut a_init = Vec::with_capacity(A_NNZ);
        for j in 0..JOINTS {
            rowval.extend([j, JOINTS + j, 14, 15, 16, 17, 18, 19]);
            a_init.extend([1.0, -1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
            colptr.push(rowval.len());
        }
        let a = CscMatrix::new(ROWS, JOINTS, colptr, rowval, a_init);
        let cones = [SupportedConeT::NonnegativeConeT(ROWS)];
        let solver = DefaultSolver::new(&p, &[0.0; JOINTS], &a, &[1.0; ROWS], &cones, settings(config)?)
            .map_err(|e| Error::Solver(format!("{e:?}")))?;
        let w = Vector6::new(
            config.linear_weight,
            config.linear_weight,
            config.linear_weight,
            config.angular_weight,
            config.angular_weight,
            config.angular_weight,
        );
        Ok(Self {
            solver,
            config: config.clone(),
            limits,
            weights: w,
            p_values: vec![0.0; P_NNZ],
            a_values: vec![0.0; A_NNZ],
            q_vector: vec![0.0; JOINTS],
            b_vector: vec![0.0; ROWS],
        })
    }

    /// The limits the solver enforces.
    pub fn limits(&self) -> &IkLimits {
        &self.limits
    }

    /// The joint-space bounds at `q`.
    pub fn bounds(&self, q: &Joints) -> JointBounds {
        JointBounds::new(&self.limits, &self.config, q)
    }

    /// Hessian and linear term of the objective: `P = JᵀWJ + λI`, `c = JᵀW v + λ q̇_posture`.
    fn objective(&self, req: &IkRequest<'_>) -> (Matrix7, Joints) {
        let j = &req.kinematics.jacobian;
        let w = Matrix6::from_diagonal(&self.weights);
        let lambda = self.config.damping;
        let posture = Joints::from(self.config.rest_posture) - req.q;
        let qdot_posture = posture * self.config.posture_gain;
        let hessian = j.transpose() * w * j + Matrix7::identity() * lambda;
        let linear = j.transpose() * (w * req.twist) + qdot_posture * lambda;
        (hessian, linear)
    }

    /// The unconstrained optimum of the objective: damped least squares.
    pub fn damped_least_squares(&self, req: &IkRequest<'_>) -> Joints {
        let (h, c) = self.objective(req);
        solve_spd(h, &c)
    }

    /// Solves one tick's QP; falls back to clamped damped least squares on any status other than
    /// Solved or AlmostSolved.
    pub fn solve(&mut self, req: &IkRequest<'_>) -> IkSolution {
        let (h, c) = self.objective(req);
        let bounds = self.bounds(req.q);
        let mut n = 0;
        for col in 0..JOINTS {
            for row in 0..=col {
                self.p_values[n] = OBJECTIVE_SCALE * h[(row, col)];
                n += 1;
            }
        }
        let jv = req.kinematics.jacobian.fixed_rows::<3>(0);
        for col in 0..JOINTS {
            let a = &mut self.a_values[8 * col..8 * col + 8];
            a[0] = 1.0;
            a[1] = -1.0;
            for r in 0..3 {
                a[2 + r] = jv[(r, col)];
                a[5 + r] = -jv[(r, col)];
            }
            self.q_vector[col] = -OBJECTIVE_SCALE * c[col];
            self.b_vector[col] = bounds.upper[col];
            self.b_vector[JOINTS + col] = -bounds.lower[col];
        }
        let k = self.config.limit_approach / self.limits.dt;
        let p: Vector3<f64> = req.kinematics.pinch.translation.vector;
        let ws = &self.config.workspace;
        for r in 0..3 {
            self.b_vector[14 + r] = k * (ws.max[r] - p[r]);
            self.b_vector[17 + r] = k * (p[r] - ws.min[r]);
        }
        let updated = self
            .solver
            .update_P(&self.p_values)
            .and_then(|()| self.solver.update_q(&self.q_vector))
            .and_then(|()| self.solver.update_A(&self.a_values))
            .and_then(|()| self.solver.update_b(&self.b_vector));
        if updated.is_ok() {
            rt_heap::scope(|| self.solver.solve());
            let solution = &self.solver.solution;
            if matches!(solution.status, SolverStatus::Solved | SolverStatus::AlmostSolved) {
                return IkSolution {
                    qdot: Joints::from_fn(|i, _| solution.x[i]),
                    status: IkStatus::Qp { iterations: solution.iterations },
                };
            }
        }
        let status = if updated.is_ok() { self.solver.solution.status } else { SolverStatus::Unsolved };
        IkSolution { qdot: clamp_to_bounds(solve_spd(h, &c), &bounds), status: IkStatus::Fallback(status) }
    }
}

/// Solves `H x = c` for the symmetric positive definite `H` (λ > 0 guarantees it).
fn solve_spd(h: Matrix7, c: &Joints) -> Joints {
    h.cholesky().map(|ch| ch.solve(c)).unwrap_or_else(Joints::zeros)
}

/// Scales `qdot` down uniformly until every component whose bound has its sign fits, then clips
/// each component to its bounds.
pub fn clamp_to_bounds(qdot: Joints, bounds: &JointBounds) -> Joints {
    let mut scale: f64 = 1.0;
    for i in 0..JOINTS {
        let (x, lo, hi) = (qdot[i], bounds.lower[i], bounds.upper[i]);
        if x > hi && hi > 0.0 {
            scale = scale.min(hi / x);
        } else if x < lo && lo < 0.0 {
            scale = scale.min(lo / x);
        }
    }
    Joints::from_fn(|i, _| (qdot[i] * scale).clamp(bounds.lower[i], bounds.upper[i]))
}
