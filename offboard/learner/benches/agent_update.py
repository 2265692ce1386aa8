"""The learner's full update in PyTorch, to set beside `cargo bench -p learner --bench agent_update`
on the same machine with the same thread count.

It computes what `learner::Agent::update` computes, for the same two agents:

- SAC-X + RHPO: seven tasks; policy torso 400-200 (layer norm and tanh after the first layer, ELU
  after the others), three shared Gaussian components with a 100-unit layer each, one categorical
  head per task with a 100-unit layer; critic torso 400-400 on observation and action, one head
  of 300 per task.
- MPO: one task, one Gaussian, policy and critic 256-256.

One update, on 128 replay segments of 4 steps (512 transitions, 640 states with the bootstrap
states), observation 168, action 5:
1. the target policy at all 640 states; 20 actions sampled per state and task from its mixture;
   the target critic scores them (no gradients), with the first layer split into a state part
   computed once per state and an action part per sample, and each task's rows through that
   task's head only (the same exact algebra as the Rust host path);
2. the target critic at the taken actions (all heads), log pi(taken) under the target;
3. per task, the E-step weights (softmax of Q / eta over the samples) and one gradient step of
   the temperature dual;
4. Retrace targets per task over each segment, the critic's squared TD loss, its backward pass
   and an Adam step;
5. the decoupled M-step (categorical, means and standard deviations each against the target's
   other parts), its KLs and penalties (the Lagrangian), the backward pass and an Adam step, then
   a step of each multiplier.

Run: `python3 offboard/learner/benches/agent_update.py [--threads N] [--updates K]`; prints the
median milliseconds per update of each agent. Runs when torch is installed and says so when not.
"""
import argparse
import copy
import math
import statistics
import sys
import time

try:
    import torch
    from torch import nn
    import torch.nn.functional as F
except ImportError:
    print("torch is not installed: pip install torch, then run this again")
    sys.exit(0)

OBS, ACT, SEGMENTS, LENGTH, SAMPLES = 168, 5, 128, 4, 20
GAMMA, LAMBDA = 0.99, 1.0
EPS, EPS_MEAN, EPS_STD, EPS_CAT = 0.1, 0.005, 1e-5, 1e-3
LOG_SQRT_2PI = 0.5 * math.log(2 * math.pi)


def mlp(inputs, widths, normalised):
    """The paper's stack: the first layer followed by layer norm and tanh when `normalised`,
    every other layer by ELU."""
    layers, fan_in = [], inputs
    for i, width in enumerate(widths):
        layers.append(nn.Linear(fan_in, width))
        layers += [nn.LayerNorm(width), nn.Tanh()] if (normalised and i == 0) else [nn.ELU()]
        fan_in = width
    return nn.Sequential(*layers), fan_in


class Policy(nn.Module):
    def __init__(self, torso, component_hidden, components, categorical_hidden, tasks):
        super().__init__()
        self.torso, width = mlp(OBS, torso, True)
        self.components = nn.ModuleList()
        for _ in range(components):
            hidden, w = mlp(width, component_hidden, False)
            self.components.append(nn.ModuleList([hidden, nn.Linear(w, ACT), nn.Linear(w, ACT)]))
        self.categoricals = nn.ModuleList()
        if components > 1:
            for _ in range(tasks):
                hidden, w = mlp(width, categorical_hidden, False)
                self.categoricals.append(nn.Sequential(hidden, nn.Linear(w, components)))
        self.tasks, self.k = tasks, components
        self.std_scale = 0.5 / math.log(2.0)

    def forward(self, s):
        """logits [rows, tasks, K], means and stds [rows, K, A]."""
        h = self.torso(s)
        means, stds = [], []
        for hidden, mean, std in self.components:
            x = hidden(h)
            means.append(torch.tanh(mean(x)))
            stds.append(F.softplus(std(x)) * self.std_scale + 1e-4)
        if self.categoricals:
            logits = torch.stack([c(h) for c in self.categoricals], 1)
        else:
            logits = torch.zeros(s.shape[0], self.tasks, 1)
        return logits, torch.stack(means, 1), torch.stack(stds, 1)


class Critic(nn.Module):
    def __init__(self, torso, head_hidden, tasks):
        super().__init__()
        self.torso, width = mlp(OBS + ACT, torso, True)
        self.heads = nn.ModuleList()
        for _ in range(tasks):
            hidden, w = mlp(width, head_hidden, False)
            self.heads.append(nn.Sequential(hidden, nn.Linear(w, 1)))

    def forward(self, s, a):
        h = self.torso(torch.cat([s, a.clamp(-1, 1)], -1))
        return torch.cat([head(h) for head in self.heads], -1)

    @torch.no_grad()
    def q_samples(self, states, actions):
        """Q_t at [tasks, N, rows, A] sampled actions: the first layer's state part once per
        state, the action part per sample, each task through its own head: [tasks, N, rows]."""
        first = self.torso[0]
        w_s, w_a = first.weight[:, :OBS], first.weight[:, OBS:]
        state_part = states @ w_s.T + first.bias
        x = state_part + actions.clamp(-1, 1) @ w_a.T
        for layer in self.torso[1:]:
            x = layer(x)
        return torch.stack([self.heads[t](x[t]).squeeze(-1) for t in range(x.shape[0])])


def mixture_log_prob(actions, log_w, means, stds):
    """log density of [..., rows, A] actions under [rows, K] log-weights and [rows, K, A]
    Gaussians: [..., rows]."""
    z = (actions.unsqueeze(-2) - means) / stds
    component = (-0.5 * z * z - stds.log()).sum(-1) - LOG_SQRT_2PI * ACT
    return torch.logsumexp(component + log_w, -1)


def decoupled_kls(online, target):
    (lo, mo, so), (lt, mt, st) = online, target
    kl_cat = (lt.softmax(-1) * (lt.log_softmax(-1) - lo.log_softmax(-1))).sum(-1).mean(0)
    kl_mean = (0.5 * (mo - mt) ** 2 / st ** 2).mean((0, 1))
    ratio = so ** 2 / st ** 2
    kl_std = (0.5 * (ratio - 1 - ratio.log())).mean((0, 1))
    return kl_cat, kl_mean, kl_std


class Agent:
    def __init__(self, policy, critic, tasks):
        self.policy, self.critic, self.tasks = policy, critic, tasks
        self.target_p = _copy(policy)
        self.target_c = _copy(critic)
        self.policy_opt = torch.optim.Adam(policy.parameters(), 3e-4)
        self.critic_opt = torch.optim.Adam(critic.parameters(), 3e-4)
        self.log_eta = torch.zeros(tasks)
        self.alpha_cat = torch.full((tasks,), 10.0)
        self.alpha_mean = torch.full((ACT,), 10.0)
        self.alpha_std = torch.full((ACT,), 1000.0)

    def update(self, batch):
        states, actions, log_mu, rewards, terminal = batch
        tasks, n = self.tasks, SAMPLES
        rows = states.shape[0]
        step_rows = torch.arange(rows).reshape(SEGMENTS, LENGTH + 1)[:, :LENGTH].reshape(-1)
        with torch.no_grad():
            # 1. Target policy samples, scored by the target critic.
            lt, mt, st = self.target_p(states)
            comp = torch.distributions.Categorical(logits=lt).sample((n,))          # [N, rows, tasks]
            comp = comp.permute(2, 0, 1)                                           # [tasks, N, rows]
            idx = comp.unsqueeze(-1).unsqueeze(-1).expand(-1, -1, -1, 1, ACT)
            mean = torch.gather(mt.expand(tasks, n, -1, -1, -1), 3, idx).squeeze(3)
            std = torch.gather(st.expand(tasks, n, -1, -1, -1), 3, idx).squeeze(3)
            sampled = mean + std * torch.randn_like(mean)                          # [tasks, N, rows, A]
            q = self.target_c.q_samples(states, sampled)                           # [tasks, N, rows]
            # 2. Target Q and log pi at the taken actions.
            step_states = states[step_rows]
            q_taken = self.target_c(step_states, actions)                          # [steps, tasks]
            log_w = lt.log_softmax(-1)[step_rows]                                  # [steps, tasks, K]
            log_pi = torch.stack([mixture_log_prob(actions, log_w[:, t], mt[step_rows], st[step_rows])
                                  for t in range(tasks)], -1)                      # [steps, tasks]
        # 3. E-step and the temperature's dual step.
        log_eta = self.log_eta.clone().requires_grad_()
        eta = F.softplus(log_eta)
        q_steps = q[:, :, step_rows]                                               # [tasks, N, steps]
        dual = eta * EPS + eta * (torch.logsumexp(q_steps / eta[:, None, None], 1) - math.log(n)).mean(-1)
        dual.sum().backward()
        self.log_eta -= 1e-2 * log_eta.grad
        weights = torch.softmax(q_steps / eta.detach()[:, None, None], 1)         # [tasks, N, steps]
        # 4. Retrace targets and the critic step.
        with torch.no_grad():
            v = q.mean(1).reshape(tasks, SEGMENTS, LENGTH + 1)
            qt = q_taken.T.reshape(tasks, SEGMENTS, LENGTH)
            c = LAMBDA * (log_pi.T - log_mu[None]).clamp(max=0).exp().reshape(tasks, SEGMENTS, LENGTH)
            r = rewards.permute(1, 0).reshape(tasks, SEGMENTS, LENGTH)
            disc = (GAMMA * (1 - terminal.float())).reshape(1, SEGMENTS, LENGTH)
            # Q_ret(t) = r_t + d_t [v_{t+1} + c_{t+1} (Q_ret(t+1) - q_{t+1})], no trace past the end.
            targets = torch.empty(tasks, SEGMENTS, LENGTH)
            targets[:, :, -1] = r[:, :, -1] + disc[:, :, -1] * v[:, :, LENGTH]
            for t in reversed(range(LENGTH - 1)):
                correction = c[:, :, t + 1] * (targets[:, :, t + 1] - qt[:, :, t + 1])
                targets[:, :, t] = r[:, :, t] + disc[:, :, t] * (v[:, :, t + 1] + correction)
            targets = targets.reshape(tasks, -1).T
        critic_loss = ((self.critic(step_states, actions) - targets) ** 2).mean()
        self.critic_opt.zero_grad()
        critic_loss.backward()
        self.critic_opt.step()
        # 5. M-step, its step, and the multipliers' step.
        lo, mo, so = self.policy(step_states)
        lt_s, mt_s, st_s = lt[step_rows], mt[step_rows], st[step_rows]
        a = sampled[:, :, step_rows]                                               # [tasks, N, steps, A]
        likelihood = 0.0
        for t in range(tasks):
            w = weights[t]
            for log_weights, means, stds in ((lo[:, t].log_softmax(-1), mt_s, st_s),
                                             (lt_s[:, t].log_softmax(-1), mo, st_s),
                                             (lt_s[:, t].log_softmax(-1), mt_s, so)):
                likelihood = likelihood + (w * mixture_log_prob(a[t], log_weights, means, stds)).sum(0).mean()
        kl_cat, kl_mean, kl_std = decoupled_kls((lo, mo, so), (lt_s, mt_s, st_s))
        loss = (-likelihood + (self.alpha_cat * kl_cat).sum() + (self.alpha_mean * kl_mean).sum()
                + (self.alpha_std * kl_std).sum())
        self.policy_opt.zero_grad()
        loss.backward()
        self.policy_opt.step()
        with torch.no_grad():
            for alpha, kl, bound in ((self.alpha_cat, kl_cat, EPS_CAT), (self.alpha_mean, kl_mean, EPS_MEAN),
                                     (self.alpha_std, kl_std, EPS_STD)):
                alpha += 1e-2 * (kl.detach() - bound)


def _copy(module):
    """A target network: a copy that records no gradients."""
    clone = copy.deepcopy(module)
    for p in clone.parameters():
        p.requires_grad_(False)
    return clone


def batch(tasks):
    rows = SEGMENTS * (LENGTH + 1)
    steps = SEGMENTS * LENGTH
    return (torch.rand(rows, OBS) * 2 - 1, torch.rand(steps, ACT) * 2 - 1, torch.full((steps,), -3.0),
            torch.rand(steps, tasks), torch.zeros(steps, dtype=torch.bool))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--updates", type=int, default=10)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    agents = {
        "mpo": Agent(Policy([256, 256], [], 1, [], 1), Critic([256, 256], [], 1), 1),
        "sacx_rhpo": Agent(Policy([400, 200], [100], 3, [100], 7), Critic([400, 400], [300], 7), 7),
    }
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads")
    for name, agent in agents.items():
        data = batch(agent.tasks)
        for _ in range(2):
            agent.update(data)
        times = []
        for _ in range(args.updates):
            start = time.perf_counter()
            agent.update(data)
            times.append((time.perf_counter() - start) * 1000)
        print(f"{name}: median {statistics.median(times):.1f} ms per update over {args.updates}")


if __name__ == "__main__":
    main()
