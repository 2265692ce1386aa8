//! The learner's networks, in burn, generic over the backend ([`crate::backend`]):
//!
//! - [`Mlp`]: the paper's feed-forward stack: the first layer followed by layer normalisation and
//!   tanh, every later layer by ELU;
//! - [`MixturePolicy`]: RHPO's policy: a shared torso, K shared Gaussian components and one
//!   categorical head per task; MPO's single Gaussian is the case K = 1, one task;
//! - [`MultiHeadCritic`]: SAC-X's critic: a shared torso over observation and action, one head per
//!   task.

use burn::module::Module;
use burn::nn::{LayerNorm, LayerNormConfig, Linear, LinearConfig};

use crate::Error;
use crate::backend::Activations;
use crate::host::{HostCritic, HostLayerNorm, HostLinear};
use crate::policy::host as values;
use burn::tensor::backend::{AutodiffBackend, Backend};
use burn::tensor::{Int, Tensor, TensorPrimitive, activation};
use serde::{Deserialize, Serialize};

/// ELU, one backend operation ([`Activations`]).
pub fn elu<B: Activations, const D: usize>(x: Tensor<B, D>) -> Tensor<B, D> {
    Tensor::from_primitive(TensorPrimitive::Float(B::elu(x.into_primitive().tensor())))
}

/// tanh, one backend operation ([`Activations`]).
pub fn tanh<B: Activations, const D: usize>(x: Tensor<B, D>) -> Tensor<B, D> {
    Tensor::from_primitive(TensorPrimitive::Float(B::tanh(x.into_primitive().tensor())))
}

/// A stack of fully connected layers. With `normalised`, the first layer is followed by layer
/// normalisation and tanh (the paper's torsos); every other layer by ELU.
#[derive(Module, Debug)]
pub struct Mlp<B: Backend> {
    layers: Vec<Linear<B>>,
    norm: Option<LayerNorm<B>>,
}

impl<B: Activations> Mlp<B> {
    /// Layers of the given widths on `inputs` features.
    pub fn new(inputs: usize, widths: &[usize], normalised: bool, device: &B::Device) -> Self {
        let mut layers = Vec::with_capacity(widths.len());
        let mut fan_in = inputs;
        for &width in widths {
            layers.push(LinearConfig::new(fan_in, width).init(device));
            fan_in = width;
        }
        let norm = match (normalised, widths.first()) {
            (true, Some(&width)) => Some(LayerNormConfig::new(width).with_epsilon(LAYER_NORM_EPSILON).init(device)),
            _ => None,
        };
        Self { layers, norm }
    }

    /// Width of the output (the input's width when there are no layers).
    pub fn outputs(&self, inputs: usize) -> usize {
        self.layers.last().map_or(inputs, |l| l.weight.dims()[1])
    }

    /// The stack applied to the last dimension of `x`.
    pub fn forward<const D: usize>(&self, mut x: Tensor<B, D>) -> Tensor<B, D> {
        for (i, layer) in self.layers.iter().enumerate() {
            x = layer.forward(x);
            x = match (&self.norm, i) {
                (Some(norm), 0) => tanh(norm.forward(x)),
                _ => elu(x),
            };
        }
        x
    }
}

/// Layer normalisation's ε (burn's default, named so the host path uses the same).
const LAYER_NORM_EPSILON: f64 = 1e-5;

/// A linear layer's parameters on the host (a layer without bias gets zeros).
fn host_linear<B: Backend>(layer: &Linear<B>) -> HostLinear {
    let outputs = layer.weight.dims()[1];
    let bias = layer.bias.as_ref().map_or_else(|| vec![0.0; outputs], |b| values(b.val()));
    HostLinear { weight: values(layer.weight.val()), bias }
}

impl<B: Backend> Mlp<B> {
    /// The layers' parameters on the host.
    fn host_layers(&self) -> Vec<HostLinear> {
        self.layers.iter().map(host_linear).collect()
    }
}

/// Shape of the policy network.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PolicyNetConfig {
    /// Shared torso widths.
    pub torso: Vec<usize>,
    /// Hidden widths of each Gaussian component's head.
    pub component_hidden: Vec<usize>,
    /// Number of Gaussian components, shared across tasks.
    pub components: usize,
    /// Hidden widths of each task's categorical head.
    pub categorical_hidden: Vec<usize>,
    /// Standard deviation of a fresh network's components.
    pub initial_std: f64,
    /// Smallest standard deviation.
    pub min_std: f64,
}

impl Default for PolicyNetConfig {
    /// The paper's RHPO policy: torso 400-200, 3 components and the task heads of 100 units.
    fn default() -> Self {
        Self {
            torso: vec![400, 200],
            component_hidden: vec![100],
            components: 3,
            categorical_hidden: vec![100],
            initial_std: 0.5,
            min_std: 1e-4,
        }
    }
}

/// Weights of fully connected layers of `widths` on `inputs` features, and their output width;
/// `None` if the count overflows. Biases and norms are left out: a lower bound of the
/// parameters, for checking a stored configuration against the parameters stored with it.
fn mlp_weights(inputs: usize, widths: &[usize]) -> Option<(usize, usize)> {
    widths
        .iter()
        .try_fold((0usize, inputs), |(sum, fan_in), &width| Some((sum.checked_add(fan_in.checked_mul(width)?)?, width)))
}

impl PolicyNetConfig {
    /// The weights of this policy's layers for `observation`-wide inputs, `action` dimensions
    /// and `tasks` tasks (a lower bound of its parameters); `None` if the count overflows.
    pub fn weights(&self, observation: usize, action: usize, tasks: usize) -> Option<usize> {
        let (torso, features) = mlp_weights(observation, &self.torso)?;
        let (hidden, width) = mlp_weights(features, &self.component_hidden)?;
        let component = hidden.checked_add(width.checked_mul(action)?.checked_mul(2)?)?;
        let mut total = torso.checked_add(component.checked_mul(self.components.max(1))?)?;
        if self.components > 1 {
            let (hidden, width) = mlp_weights(features, &self.categorical_hidden)?;
            total = total.checked_add(hidden.checked_add(width.checked_mul(self.components)?)?.checked_mul(tasks)?)?;
        }
        Some(total)
    }

    /// The paper's MPO policy: 256-256, one Gaussian.
    pub fn mpo() -> Self {
        Self {
            torso: vec![256, 256],
            component_hidden: vec![],
            components: 1,
            categorical_hidden: vec![],
            ..Self::default()
        }
    }
}

/// One Gaussian component: a small stack, then the mean (through tanh, inside the action box)
/// and the standard deviation (through softplus).
#[derive(Module, Debug)]
pub struct Component<B: Backend> {
    hidden: Mlp<B>,
    mean: Linear<B>,
    std: Linear<B>,
}

/// What the policy network says at a batch of states.
#[derive(Debug, Clone)]
pub struct PolicyOutput<B: Backend> {
    /// `[rows, tasks, K]` categorical logits.
    pub logits: Tensor<B, 3>,
    /// `[rows, K, A]` component means.
    pub means: Tensor<B, 3>,
    /// `[rows, K, A]` component standard deviations.
    pub stds: Tensor<B, 3>,
}

impl<B: Backend> PolicyOutput<B> {
    /// The outputs at the rows `rows` of the batch.
    pub fn select(&self, rows: Tensor<B, 1, Int>) -> Self {
        let pick = |x: &Tensor<B, 3>| x.clone().select(0, rows.clone());
        Self { logits: pick(&self.logits), means: pick(&self.means), stds: pick(&self.stds) }
    }
}

impl<B: AutodiffBackend> PolicyOutput<B> {
    /// Outputs of the inner backend as constants of the training backend (no gradient flows
    /// into them).
    pub fn from_inner(inner: PolicyOutput<B::InnerBackend>) -> Self {
        Self {
            logits: Tensor::from_inner(inner.logits),
            means: Tensor::from_inner(inner.means),
            stds: Tensor::from_inner(inner.stds),
        }
    }
}

/// RHPO's policy network (MPO's with one component and one task).
#[derive(Module, Debug)]
pub struct MixturePolicy<B: Backend> {
    torso: Mlp<B>,
    components: Vec<Component<B>>,
    categoricals: Vec<(Mlp<B>, Linear<B>)>,
    tasks: usize,
    std_scale: f64,
    min_std: f64,
}

/// `softplus(0)`, so that a fresh component's standard deviation is the configured one.
const SOFTPLUS_ZERO: f64 = std::f64::consts::LN_2;

impl<B: Activations> MixturePolicy<B> {
    /// A fresh policy for `observation`-wide inputs, `action` dimensions and `tasks` tasks.
    pub fn new(config: &PolicyNetConfig, observation: usize, action: usize, tasks: usize, device: &B::Device) -> Self {
        let torso = Mlp::new(observation, &config.torso, true, device);
        let features = torso.outputs(observation);
        let components = (0..config.components.max(1))
            .map(|_| {
                let hidden = Mlp::new(features, &config.component_hidden, false, device);
                let width = hidden.outputs(features);
                Component {
                    hidden,
                    mean: LinearConfig::new(width, action).init(device),
                    std: LinearConfig::new(width, action).init(device),
                }
            })
            .collect();
        // With one component the categorical is trivial and has no head.
        let categoricals = if config.components > 1 {
            (0..tasks)
                .map(|_| {
                    let hidden = Mlp::new(features, &config.categorical_hidden, false, device);
                    let width = hidden.outputs(features);
                    (hidden, LinearConfig::new(width, config.components).init(device))
                })
                .collect()
        } else {
            Vec::new()
        };
        Self {
            torso,
            components,
            categoricals,
            tasks,
            std_scale: config.initial_std / SOFTPLUS_ZERO,
            min_std: config.min_std,
        }
    }

    /// Number of components.
    pub fn components(&self) -> usize {
        self.components.len()
    }

    /// Number of tasks.
    pub fn tasks(&self) -> usize {
        self.tasks
    }

    /// The distribution's parameters at `[rows, observation]` states.
    pub fn forward(&self, states: Tensor<B, 2>) -> PolicyOutput<B> {
        let rows = states.dims()[0];
        let features = self.torso.forward(states);
        let (mut means, mut stds) = (Vec::new(), Vec::new());
        for component in &self.components {
            let h = component.hidden.forward(features.clone());
            means.push(tanh(component.mean.forward(h.clone())).unsqueeze_dim(1));
            let std = activation::softplus(component.std.forward(h), 1.0).mul_scalar(self.std_scale);
            stds.push(std.add_scalar(self.min_std).unsqueeze_dim(1));
        }
        let logits = if self.categoricals.is_empty() {
            Tensor::zeros([rows, self.tasks, 1], &features.device())
        } else {
            let heads = self
                .categoricals
                .iter()
                .map(|(hidden, out)| out.forward(hidden.forward(features.clone())).unsqueeze_dim(1));
            Tensor::cat(heads.collect(), 1)
        };
        PolicyOutput { logits, means: Tensor::cat(means, 1), stds: Tensor::cat(stds, 1) }
    }
}

/// Shape of the critic network.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CriticNetConfig {
    /// Shared torso widths (the first with layer norm and tanh).
    pub torso: Vec<usize>,
    /// Hidden widths of each task's head, before its output unit.
    pub head_hidden: Vec<usize>,
}

impl Default for CriticNetConfig {
    /// The paper's SAC-X critic: torso 400-400, heads of 300.
    fn default() -> Self {
        Self { torso: vec![400, 400], head_hidden: vec![300] }
    }
}

impl CriticNetConfig {
    /// The weights of this critic's layers (a lower bound of its parameters, as for
    /// [`PolicyNetConfig::weights`]).
    pub fn weights(&self, observation: usize, action: usize, tasks: usize) -> Option<usize> {
        let (torso, features) = mlp_weights(observation.checked_add(action)?, &self.torso)?;
        let (hidden, width) = mlp_weights(features, &self.head_hidden)?;
        torso.checked_add(hidden.checked_add(width)?.checked_mul(tasks)?)
    }

    /// The paper's MPO critic: 256-256 and one output.
    pub fn mpo() -> Self {
        Self { torso: vec![256, 256], head_hidden: vec![] }
    }
}

/// SAC-X's critic: `Q_t(s, a)` for every task `t` from one shared torso.
#[derive(Module, Debug)]
pub struct MultiHeadCritic<B: Backend> {
    torso: Mlp<B>,
    heads: Vec<(Mlp<B>, Linear<B>)>,
}

impl<B: Activations> MultiHeadCritic<B> {
    /// A fresh critic.
    pub fn new(config: &CriticNetConfig, observation: usize, action: usize, tasks: usize, device: &B::Device) -> Self {
        let torso = Mlp::new(observation + action, &config.torso, true, device);
        let features = torso.outputs(observation + action);
        let heads = (0..tasks)
            .map(|_| {
                let hidden = Mlp::new(features, &config.head_hidden, false, device);
                let width = hidden.outputs(features);
                (hidden, LinearConfig::new(width, 1).init(device))
            })
            .collect();
        Self { torso, heads }
    }

    /// The shared features of `[rows, observation]` states and `[rows, action]` actions
    /// (actions are clipped to the box, as the cell clips them).
    fn features(&self, states: Tensor<B, 2>, actions: Tensor<B, 2>) -> Tensor<B, 2> {
        self.torso.forward(Tensor::cat(vec![states, actions.clamp(-1.0, 1.0)], 1))
    }

    /// The parameters on the host, for the no-grad path of [`crate::host`]; a critic without a
    /// torso has none.
    pub fn to_host(&self, observation: usize) -> Result<HostCritic, Error> {
        let Some(norm) = self.torso.norm.as_ref() else {
            return Err(Error::Config("the critic needs at least one torso layer".into()));
        };
        let width = norm.gamma.dims()[0];
        let norm = HostLayerNorm {
            gamma: values(norm.gamma.val()),
            beta: norm.beta.as_ref().map_or_else(|| vec![0.0; width], |b| values(b.val())),
            epsilon: LAYER_NORM_EPSILON as f32,
        };
        let heads = self.heads.iter().map(|(hidden, out)| (hidden.host_layers(), host_linear(out))).collect();
        Ok(HostCritic { torso: self.torso.host_layers(), norm, heads, observation })
    }

    /// Every task's values: `[rows, tasks]`.
    pub fn forward(&self, states: Tensor<B, 2>, actions: Tensor<B, 2>) -> Tensor<B, 2> {
        let features = self.features(states, actions);
        let heads = self.heads.iter().map(|(hidden, out)| out.forward(hidden.forward(features.clone())));
        Tensor::cat(heads.collect(), 1)
    }
}
