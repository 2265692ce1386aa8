//! A no-grad inference path for the target critic on the host, for the E-step's many rows
//! (SAC-X at batch 512: 7 tasks × 20 samples × 640 states = 89,600 rows per update, most of an
//! update's arithmetic).
//!
//! It computes what [`MultiHeadCritic::forward`](crate::nets::MultiHeadCritic) computes, in
//! the same order of layers, with three differences that change no value beyond rounding:
//!
//! - the first layer `W [s; a] + b` is split into `W_s s + b`, computed once per state, and
//!   `W_a a`, added per sampled action;
//! - each task's rows go through that task's head alone;
//! - rows go through all the layers in blocks that stay in a core's cache, one block per thread,
//!   with matrix products straight to the gemm crate into buffers kept across updates, and
//!   bias, layer norm and activations applied in place over slices ([`activation`]).

pub mod activation;

use gemm::Parallelism;
use rayon::prelude::*;

/// A fully connected layer: `y = x W + b`, `W` row-major `[inputs][outputs]`.
#[derive(Debug, Clone, PartialEq)]
pub struct HostLinear {
    /// `[inputs][outputs]`.
    pub weight: Vec<f32>,
    /// `[outputs]`.
    pub bias: Vec<f32>,
}

impl HostLinear {
    /// Output width.
    pub fn outputs(&self) -> usize {
        self.bias.len()
    }

    /// Input width.
    pub fn inputs(&self) -> usize {
        self.weight.len() / self.outputs().max(1)
    }

    /// `out = x W + b` for `rows` rows of `x` (`out` is overwritten), on the calling thread.
    fn forward(&self, x: &[f32], rows: usize, out: &mut [f32]) {
        let n = self.outputs();
        fill_rows(&mut out[..rows * n], &self.bias);
        matmul_add(&mut out[..rows * n], x, &self.weight, (rows, self.inputs(), n), Parallelism::None);
    }
}

/// Layer normalisation's parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct HostLayerNorm {
    /// Scale.
    pub gamma: Vec<f32>,
    /// Shift.
    pub beta: Vec<f32>,
    /// Added to the variance.
    pub epsilon: f32,
}

/// The critic's parameters on the host.
#[derive(Debug, Clone, PartialEq)]
pub struct HostCritic {
    /// The torso's layers: the first followed by layer norm and tanh, the others by ELU.
    pub torso: Vec<HostLinear>,
    /// The first layer's normalisation.
    pub norm: HostLayerNorm,
    /// Per task: hidden layers (ELU), then the output unit.
    pub heads: Vec<(Vec<HostLinear>, HostLinear)>,
    /// Observation width (the first layer's inputs are the observation, then the action).
    pub observation: usize,
}

/// Buffers of the host path, kept across calls so that an update allocates nothing here once
/// they have grown (each worker thread also keeps its block's buffers, [`Block`]).
#[derive(Debug, Default)]
pub struct Scratch {
    state_part: Vec<f32>,
    q: Vec<f32>,
}

/// Rows evaluated together, layer after layer, by one thread: the block's activations (256 rows
/// of 400 values, 400 KB) stay in its core's cache between a matrix product and the
/// activation that follows, where whole 12,800-row layers went out to memory and back.
const BLOCK_ROWS: usize = 256;

/// One block's activations, ping and pong.
#[derive(Debug, Default)]
struct Block {
    x: Vec<f32>,
    y: Vec<f32>,
    actions: Vec<f32>,
}

thread_local! {
    /// Each worker thread's block buffers, reused across blocks and updates.
    static BLOCK: std::cell::RefCell<Block> = std::cell::RefCell::default();
}

/// `buffer` grown to at least `len` values.
fn at_least(buffer: &mut Vec<f32>, len: usize) -> &mut [f32] {
    if buffer.len() < len {
        buffer.resize(len, 0.0);
    }
    &mut buffer[..len]
}

/// Every row of `out` set to `row`.
fn fill_rows(out: &mut [f32], row: &[f32]) {
    for chunk in out.chunks_exact_mut(row.len()) {
        chunk.copy_from_slice(row);
    }
}

/// `out[m×n] += a[m×k] · b[k×n]`, all row-major and contiguous, with gemm's `parallelism`.
fn matmul_add(out: &mut [f32], a: &[f32], b: &[f32], (m, k, n): (usize, usize, usize), parallelism: Parallelism) {
    assert!(out.len() >= m * n && a.len() >= m * k && b.len() >= k * n, "matmul_add: shapes do not fit");
    // SAFETY: the three slices hold at least the elements the strides below reach (asserted
    // above), `out` is borrowed mutably so it aliases neither input, and gemm reads and writes
    // nothing else.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            out.as_mut_ptr(),
            1,
            n as isize,
            true,
            a.as_ptr(),
            1,
            k as isize,
            b.as_ptr(),
            1,
            n as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            parallelism,
        );
    }
}

impl HostCritic {
    /// `Q_task(s_r, a)` for every row `r` of `states` (`[rows][observation]`) and each of its
    /// `samples` actions (`actions`: `[samples][rows][action]`, clipped to the box as the cell
    /// clips them): `[samples][rows]`, in `scratch`.
    ///
    /// # Panics
    /// If `task` has no head or `actions` holds fewer than `samples × rows × action` values (a
    /// caller's mistake: the agent checks its batches before it calls this).
    pub fn q_samples<'s>(
        &self,
        task: usize,
        states: &[f32],
        actions: &[f32],
        samples: usize,
        scratch: &'s mut Scratch,
    ) -> &'s [f32] {
        let rows = states.len() / self.observation.max(1);
        self.state_part(states, rows, scratch);
        self.q_from_state_part(task, actions, rows, samples, scratch)
    }

    /// The first layer's state part, `W_s s + b`, for `rows` states: `[rows][width]` in
    /// `scratch.state_part`. Shared by every task and sample at these states.
    pub fn state_part(&self, states: &[f32], rows: usize, scratch: &mut Scratch) {
        let first = &self.torso[0];
        let width = first.outputs();
        let out = at_least(&mut scratch.state_part, rows * width);
        fill_rows(out, &first.bias);
        // The first `observation` rows of W are the state's.
        let weight = &first.weight[..self.observation * width];
        matmul_add(out, states, weight, (rows, self.observation, width), Parallelism::Rayon(0));
    }

    /// Like [`HostCritic::q_samples`], from a state part already in `scratch`: blocks of rows
    /// on every core rayon has. Panics as `q_samples` does.
    pub fn q_from_state_part<'s>(
        &self,
        task: usize,
        actions: &[f32],
        rows: usize,
        samples: usize,
        scratch: &'s mut Scratch,
    ) -> &'s [f32] {
        let Scratch { state_part, q } = scratch;
        let state_part = &state_part[..rows * self.torso[0].outputs()];
        let action = self.torso[0].inputs() - self.observation;
        let q = at_least(q, samples * rows);
        q.par_chunks_mut(BLOCK_ROWS).enumerate().for_each(|(b, q)| {
            let start = b * BLOCK_ROWS;
            let actions = &actions[start * action..][..q.len() * action];
            BLOCK.with_borrow_mut(|block| self.block(task, state_part, start, actions, q, block));
        });
        q
    }

    /// Rows `start..start + q.len()` of the `[samples][rows]` evaluation, into `q`.
    fn block(&self, task: usize, state_part: &[f32], start: usize, actions: &[f32], q: &mut [f32], block: &mut Block) {
        let first = &self.torso[0];
        let width = first.outputs();
        let action = first.inputs() - self.observation;
        let rows = state_part.len() / width;
        let m = q.len();
        let (hidden, out) = &self.heads[task];
        let widest = self.torso.iter().chain(hidden).map(HostLinear::outputs).max().unwrap_or(1);
        let Block { x, y, actions: clipped } = block;
        let (mut x, mut y) = (at_least(x, m * widest), at_least(y, m * widest));
        // First layer: each row's state part, plus W_a a for its clipped action.
        for (i, row) in x[..m * width].chunks_exact_mut(width).enumerate() {
            let state = (start + i) % rows;
            row.copy_from_slice(&state_part[state * width..][..width]);
        }
        let clipped = at_least(clipped, m * action);
        for (c, a) in clipped.iter_mut().zip(actions) {
            *c = a.clamp(-1.0, 1.0);
        }
        let weight = &first.weight[self.observation * width..];
        matmul_add(x, clipped, weight, (m, action, width), Parallelism::None);
        activation::layer_norm(&mut x[..m * width], &self.norm.gamma, &self.norm.beta, self.norm.epsilon);
        activation::tanh(&mut x[..m * width]);
        // The rest of the torso, then the task's head, each followed by ELU.
        for layer in self.torso[1..].iter().chain(hidden) {
            layer.forward(x, m, y);
            activation::elu(&mut y[..m * layer.outputs()]);
            std::mem::swap(&mut x, &mut y);
        }
        let inputs = out.inputs();
        for (value, features) in q.iter_mut().zip(x.chunks_exact(inputs)) {
            *value = out.bias[0] + features.iter().zip(&out.weight).map(|(f, w)| f * w).sum::<f32>();
        }
    }
}
