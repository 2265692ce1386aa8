//! The tensor versions of [`learner::batched`] against the plain-number reference
//! implementations they replace in the update: the same values, to `f32` rounding, for random
//! shapes and values.

use burn::tensor::{Tensor, TensorData};
use learner::backend::Cpu;
use learner::batched::{estep, mixture, retrace};
use learner::mixture::GaussianMixture;
use learner::nets::PolicyOutput;
use proptest::prelude::*;
use rand::SeedableRng;
use rand::rngs::SmallRng;

fn tensor<const D: usize>(values: &[f64], shape: [usize; D]) -> Tensor<Cpu, D> {
    Tensor::from_data(TensorData::new(values.to_vec(), shape).convert::<f32>(), &Default::default())
}

fn values<const D: usize>(t: Tensor<Cpu, D>) -> Vec<f64> {
    t.into_data().convert::<f64>().to_vec().unwrap()
}

/// Whether `got` is `want` to within `tolerance` relative to `1 + |want|`.
fn close(got: f64, want: f64, tolerance: f64) -> bool {
    (got - want).abs() <= tolerance * (1.0 + want.abs())
}

/// A policy's outputs for `rows` states, `tasks` tasks, `k` components and `a` dimensions:
/// logits in [−3, 3], means in [−1, 1], standard deviations in [0.05, 2].
fn policy_output() -> impl Strategy<Value = (usize, usize, usize, usize, Vec<f64>, Vec<f64>, Vec<f64>)> {
    (1..5usize, 1..4usize, 1..4usize, 1..4usize).prop_flat_map(|(rows, tasks, k, a)| {
        (
            Just(rows),
            Just(tasks),
            Just(k),
            Just(a),
            prop::collection::vec(-3.0..3.0f64, rows * tasks * k),
            prop::collection::vec(-1.0..1.0f64, rows * k * a),
            prop::collection::vec(0.05..2.0f64, rows * k * a),
        )
    })
}

/// The reference mixture of task `task` at row `row`, from the values as `f32` holds them.
fn reference(
    (tasks, k, a): (usize, usize, usize),
    (logits, means, stds): (&[f64], &[f64], &[f64]),
    row: usize,
    task: usize,
) -> GaussianMixture {
    let f32_ = |x: f64| x as f32 as f64;
    let l: Vec<f64> = logits[(row * tasks + task) * k..][..k].iter().map(|&x| f32_(x)).collect();
    let part = |v: &[f64]| (0..k).map(|c| v[(row * k + c) * a..][..a].iter().map(|&x| f32_(x)).collect()).collect();
    GaussianMixture::new(&l, part(means), part(stds)).unwrap()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn the_log_density_is_the_reference_mixtures(
        (rows, tasks, k, a, logits, means, stds) in policy_output(),
        n in 1..4usize,
        seed in any::<u64>(),
    ) {
        use rand::Rng;
        let mut rng = SmallRng::seed_from_u64(seed);
        let actions: Vec<f64> = (0..n * rows * a).map(|_| rng.random_range(-2.0..2.0)).collect();
        let policy = PolicyOutput {
            logits: tensor(&logits, [rows, tasks, k]),
            means: tensor(&means, [rows, k, a]),
            stds: tensor(&stds, [rows, k, a]),
        };
        // All N actions at once under task 0's mixture, and one action per row under every task's.
        let log_w = burn::tensor::activation::log_softmax(policy.logits.clone(), 2).narrow(1, 0, 1).reshape([rows, k]);
        let lp = values(mixture::log_prob(tensor(&actions, [n, rows, a]), log_w, policy.means.clone(), policy.stds.clone()));
        let per_task = values(mixture::log_prob_per_task(&policy, tensor(&actions[..rows * a], [rows, a])));
        for row in 0..rows {
            for j in 0..n {
                let action: Vec<f64> = actions[(j * rows + row) * a..][..a].iter().map(|&x| x as f32 as f64).collect();
                let want = reference((tasks, k, a), (&logits, &means, &stds), row, 0).log_prob(&action);
                prop_assert!(close(lp[j * rows + row], want, 1e-4), "N {j}, row {row}: {} vs {want}", lp[j * rows + row]);
            }
            for task in 0..tasks {
                let action: Vec<f64> = actions[row * a..][..a].iter().map(|&x| x as f32 as f64).collect();
                let want = reference((tasks, k, a), (&logits, &means, &stds), row, task).log_prob(&action);
                let got = per_task[task * rows + row];
                prop_assert!(close(got, want, 1e-4), "task {task}, row {row}: {got} vs {want}");
            }
        }
    }

    #[test]
    fn samples_are_the_reference_mixtures_for_the_same_noise(
        (rows, tasks, k, a, logits, means, stds) in policy_output(),
        n in 1..5usize,
        seed in any::<u64>(),
    ) {
        let policy = PolicyOutput {
            logits: tensor(&logits, [rows, tasks, k]),
            means: tensor(&means, [rows, k, a]),
            stds: tensor(&stds, [rows, k, a]),
        };
        let noise = mixture::Noise::<Cpu>::draw(&mut SmallRng::seed_from_u64(seed), [tasks, n, rows, a], &Default::default());
        let samples = values(mixture::sample(&policy, &noise));
        let (u, z) = (values(noise.uniform), values(noise.normal));
        for task in 0..tasks {
            for j in 0..n {
                for row in 0..rows {
                    let i = (task * n + j) * rows + row;
                    let m = reference((tasks, k, a), (&logits, &means, &stds), row, task);
                    let want = m.sample_with(u[i], &z[i * a..][..a]);
                    let got = &samples[i * a..][..a];
                    let same = got.iter().zip(&want).all(|(g, w)| close(*g, *w, 1e-5));
                    // Where f32 and f64 round a cumulative weight to either side of u, the two
                    // may pick neighbouring components; nowhere else.
                    let at_a_boundary = (1..k).any(|c| (m.weights()[..c].iter().sum::<f64>() - u[i]).abs() < 1e-6);
                    prop_assert!(same || at_a_boundary, "task {task}, sample {j}, row {row}: {got:?} vs {want:?}");
                }
            }
        }
    }

    #[test]
    fn the_e_step_is_the_references_for_every_task(
        (tasks, n, rows) in (1..4usize, 1..8usize, 1..6usize),
        seed in any::<u64>(),
    ) {
        use rand::Rng;
        let mut rng = SmallRng::seed_from_u64(seed);
        let q: Vec<f64> = (0..tasks * n * rows).map(|_| rng.random_range(-50.0..50.0f32) as f64).collect();
        let eta: Vec<f64> = (0..tasks).map(|_| rng.random_range(0.05..20.0)).collect();
        let epsilon: Vec<f64> = (0..tasks).map(|_| rng.random_range(0.01..0.5)).collect();
        let step = estep::e_step(tensor(&q, [tasks, n, rows]), &eta, &epsilon);
        let weights = values(step.weights);
        for task in 0..tasks {
            // The reference takes one task's values row by row: [rows][N].
            let rows_by_samples: Vec<f64> =
                (0..rows).flat_map(|r| (0..n).map(move |j| (r, j))).map(|(r, j)| q[(task * n + j) * rows + r]).collect();
            let want = learner::estep::e_step(&rows_by_samples, n, eta[task], epsilon[task]);
            for r in 0..rows {
                for j in 0..n {
                    let (got, w) = (weights[(task * n + j) * rows + r], want.weights[r * n + j]);
                    prop_assert!((got - w).abs() < 1e-4, "task {task}, row {r}, sample {j}: {got} vs {w}");
                }
            }
            prop_assert!(close(step.kl[task], want.kl, 1e-3), "KL {} vs {}", step.kl[task], want.kl);
            prop_assert!(close(step.dual_gradient[task], want.dual_gradient, 1e-3));
            prop_assert!(close(step.dual[task], want.dual, 1e-4), "dual {} vs {}", step.dual[task], want.dual);
        }
    }

    #[test]
    fn retrace_is_the_references_for_every_task_and_segment(
        (tasks, segments, n) in (1..4usize, 1..4usize, 1..7usize),
        seed in any::<u64>(),
    ) {
        use rand::Rng;
        let mut rng = SmallRng::seed_from_u64(seed);
        let mut draw = |len: usize, lo: f64, hi: f64| -> Vec<f64> {
            (0..len).map(|_| rng.random_range(lo..hi) as f32 as f64).collect()
        };
        let rewards = draw(tasks * segments * n, -1.0, 1.0);
        let q = draw(tasks * segments * n, -10.0, 10.0);
        let v = draw(tasks * segments * (n + 1), -10.0, 10.0);
        let c = draw(tasks * segments * n, 0.0, 1.0);
        let gamma = draw(1, 0.5, 1.0)[0];
        // Some steps end their episode.
        let discounts: Vec<f64> = draw(segments * n, 0.0, 1.0).into_iter().map(|x| if x < 0.2 { 0.0 } else { gamma }).collect();
        let targets = values(retrace::retrace(&retrace::Segments {
            rewards: tensor(&rewards, [tasks, segments, n]),
            discounts: tensor(&discounts, [1, segments, n]),
            q: tensor(&q, [tasks, segments, n]),
            values: tensor(&v, [tasks, segments, n + 1]),
            traces: tensor(&c, [tasks, segments, n]),
        }));
        for task in 0..tasks {
            for s in 0..segments {
                let at = |x: &[f64], width: usize| x[(task * segments + s) * width..][..width].to_vec();
                let (mut q_ref, mut c_ref) = (at(&q, n), at(&c, n));
                let v_ref = at(&v, n + 1);
                q_ref.push(v_ref[n]);
                c_ref.push(0.5);
                let d = discounts[s * n..][..n].iter().map(|&x| x as f32 as f64).collect::<Vec<_>>();
                let want = learner::retrace::retrace(&learner::retrace::Segment {
                    rewards: &at(&rewards, n), discounts: &d, q: &q_ref, v: &v_ref, c: &c_ref,
                });
                for (t, w) in want.iter().enumerate() {
                    let got = targets[(task * segments + s) * n + t];
                    prop_assert!(close(got, *w, 1e-5), "task {task}, segment {s}, step {t}: {got} vs {w}");
                }
            }
        }
    }

    #[test]
    fn trace_coefficients_are_the_references(
        pairs in prop::collection::vec((prop_oneof![-50.0..50.0f64, Just(f64::NEG_INFINITY), Just(f64::INFINITY)],
                                        prop_oneof![-50.0..50.0f64, Just(f64::NEG_INFINITY), Just(1e30)]), 1..20),
        lambda in 0.0..1.0f64,
    ) {
        let (log_pi, log_mu): (Vec<f64>, Vec<f64>) = pairs.iter().copied().unzip();
        let len = pairs.len();
        let got = values(retrace::trace_coefficients(tensor(&log_pi, [len]), tensor(&log_mu, [len]), lambda));
        for (i, (p, m)) in pairs.iter().enumerate() {
            let want = learner::retrace::trace_coefficient(*p as f32 as f64, *m as f32 as f64, lambda);
            prop_assert!(close(got[i], want, 1e-5), "log π {p}, log μ {m}: {} vs {want}", got[i]);
        }
    }
}

#[test]
fn the_e_step_moves_each_temperature_as_the_reference_moves_it() {
    // Q = [0, 1] at η = 0.01: the weights are nearly one-hot, far over ε, so η must rise; and
    // Q = [0, 0]: uniform weights, KL 0 < ε, so it must fall. One task each, stepped together.
    let q = tensor(&[0.0, 1.0, 0.0, 0.0], [2, 2, 1]);
    let mut duals = vec![learner::dual::Dual::new(0.01, 0.1, 0.01), learner::dual::Dual::new(1.0, 0.1, 0.01)];
    let mut reference = duals.clone();
    estep::e_step_and_update(q, &mut duals);
    learner::estep::e_step_and_update(&[0.0, 1.0], 2, &mut reference[0]);
    learner::estep::e_step_and_update(&[0.0, 0.0], 2, &mut reference[1]);
    assert!(duals[0].value() > 0.01 && duals[1].value() < 1.0, "{duals:?}");
    for (got, want) in duals.iter().zip(&reference) {
        assert!((got.value() - want.value()).abs() < 1e-9 * want.value(), "{} vs {}", got.value(), want.value());
    }
}
