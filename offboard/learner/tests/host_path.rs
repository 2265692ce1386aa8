//! The host path of the target critic ([`learner::host`]) against the burn network it copies:
//! the same values, to rounding, for every task, state and sampled action (actions beyond the
//! box included: both clip them).

use burn::tensor::{Tensor, TensorData};
use learner::backend::Cpu;
use learner::host::Scratch;
use learner::nets::{CriticNetConfig, MultiHeadCritic};
use proptest::prelude::*;

const OBS: usize = 7;
const ACT: usize = 3;
const TASKS: usize = 3;

fn critic(seed: u64, head_hidden: Vec<usize>) -> MultiHeadCritic<Cpu> {
    use burn::tensor::backend::Backend;
    let device = Default::default();
    Cpu::seed(&device, seed);
    MultiHeadCritic::new(&CriticNetConfig { torso: vec![24, 16], head_hidden }, OBS, ACT, TASKS, &device)
}

fn tensor(values: &[f32], rows: usize, width: usize) -> Tensor<Cpu, 2> {
    Tensor::from_data(TensorData::new(values.to_vec(), [rows, width]), &Default::default())
}

/// The largest difference of the host path from the network, relative to `1 + |Q|`.
fn worst_difference(net: &MultiHeadCritic<Cpu>, states: &[f32], actions: &[f32], samples: usize) -> f32 {
    let rows = states.len() / OBS;
    let host = net.to_host(OBS).unwrap();
    // Every (sample, row) pair through the network, in the host path's [samples][rows] order.
    let repeated: Vec<f32> = (0..samples).flat_map(|_| states.iter().copied()).collect();
    let q = net.forward(tensor(&repeated, samples * rows, OBS), tensor(actions, samples * rows, ACT));
    let q: Vec<f32> = q.into_data().to_vec().unwrap();
    let mut scratch = Scratch::default();
    let mut worst = 0.0f32;
    for task in 0..TASKS {
        let got = host.q_samples(task, states, actions, samples, &mut scratch);
        assert_eq!(got.len(), samples * rows);
        for (i, &g) in got.iter().enumerate() {
            let want = q[i * TASKS + task];
            worst = worst.max((g - want).abs() / (1.0 + want.abs()));
        }
    }
    worst
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]

    #[test]
    fn the_host_path_computes_what_the_network_computes(
        seed in 0u64..1000,
        rows in 1usize..6,
        samples in 1usize..5,
        with_hidden in any::<bool>(),
        values in prop::collection::vec(-3.0f32..3.0, 5 * 6 * (OBS + ACT)),
    ) {
        let net = critic(seed, if with_hidden { vec![12] } else { vec![] });
        let (states, actions) = values.split_at(rows * OBS);
        let worst = worst_difference(&net, states, &actions[..samples * rows * ACT], samples);
        prop_assert!(worst <= 1e-4, "{worst}");
    }
}

#[test]
fn many_blocks_of_rows_are_evaluated_in_their_places() {
    // 7 samples of 100 states: 700 rows, in several blocks, the last one short.
    let (rows, samples) = (100, 7);
    let value = |i: usize| (i as f32 * 0.731).sin() * 2.5;
    let states: Vec<f32> = (0..rows * OBS).map(value).collect();
    let actions: Vec<f32> = (0..samples * rows * ACT).map(|i| value(i + 7919)).collect();
    let worst = worst_difference(&critic(3, vec![12]), &states, &actions, samples);
    assert!(worst <= 1e-4, "{worst}");
}

#[test]
fn a_critic_without_a_torso_has_no_host_path() {
    let net = MultiHeadCritic::<Cpu>::new(
        &CriticNetConfig { torso: vec![], head_hidden: vec![4] },
        OBS,
        ACT,
        TASKS,
        &Default::default(),
    );
    assert!(net.to_host(OBS).is_err());
}
