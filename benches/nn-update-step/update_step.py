"""One MPO update step of the paper's networks in PyTorch, to compare with the Rust benchmark
(`cargo run --release --manifest-path benches/nn-update-step/Cargo.toml`) side by side on the same machine.

Networks (paper, appendix "MPO"): policy and critic 256-256, the first layer followed by layer
normalisation and tanh, then ELU. Batch 512, 20 action samples per state, observation = three
ticks of the 56 observation features (with the last action), action 5-D.

One step: the critic's TD loss against targets from the target networks (expected Q over 20
target-policy samples), the E-step weights (softmax of target Q over 20 samples, temperature
fixed), the M-step loss with decoupled mean and covariance terms and their KL penalties, both
backward passes and both Adam steps. Prints the median of the timed steps.

Runs when torch is installed and says so when it is not.
"""
import statistics
import sys
import time

try:
    import torch
    from torch import nn
except ImportError:
    print("torch is not installed: pip install torch, then run this again")
    sys.exit(0)

OBS, ACT, HIDDEN, BATCH, SAMPLES = 3 * 56, 5, 256, 512, 20


def torso(inputs):
    return nn.Sequential(nn.Linear(inputs, HIDDEN), nn.LayerNorm(HIDDEN), nn.Tanh(),
                         nn.Linear(HIDDEN, HIDDEN), nn.ELU())


class Policy(nn.Module):
    def __init__(self):
        super().__init__()
        self.torso = torso(OBS)
        self.mean = nn.Linear(HIDDEN, ACT)
        self.std = nn.Linear(HIDDEN, ACT)

    def forward(self, s):
        h = self.torso(s)
        return self.mean(h), nn.functional.softplus(self.std(h)) + 1e-3


class Critic(nn.Module):
    def __init__(self):
        super().__init__()
        self.net = nn.Sequential(torso(OBS + ACT), nn.Linear(HIDDEN, 1))

    def forward(self, s, a):
        return self.net(torch.cat([s, a], dim=-1)).squeeze(-1)


def normal_log_prob(x, mean, std):
    return (-0.5 * ((x - mean) / std) ** 2 - std.log() - 0.9189385332046727).sum(-1)


def main():
    torch.manual_seed(0)
    threads = torch.get_num_threads()
    policy, critic = Policy(), Critic()
    target_policy, target_critic = Policy(), Critic()
    target_policy.load_state_dict(policy.state_dict())
    target_critic.load_state_dict(critic.state_dict())
    p_opt = torch.optim.Adam(policy.parameters(), lr=3e-4)
    c_opt = torch.optim.Adam(critic.parameters(), lr=3e-4)
    s = torch.randn(BATCH, OBS)
    a = torch.randn(BATCH, ACT)
    r = torch.randn(BATCH)
    s2 = torch.randn(BATCH, OBS)
    eta, alpha_mu, alpha_sigma = 1.0, 1.0, 1.0

    def step():
        with torch.no_grad():
            m2, sd2 = target_policy(s2)
            a2 = m2.unsqueeze(0) + sd2.unsqueeze(0) * torch.randn(SAMPLES, BATCH, ACT)
            q2 = target_critic(s2.expand(SAMPLES, BATCH, OBS), a2).mean(0)
            y = r + 0.99 * q2
            mt, sdt = target_policy(s)
            samples = mt.unsqueeze(0) + sdt.unsqueeze(0) * torch.randn(SAMPLES, BATCH, ACT)
            qs = target_critic(s.expand(SAMPLES, BATCH, OBS), samples)
            w = torch.softmax(qs / eta, dim=0)
        c_loss = ((critic(s, a) - y) ** 2).mean()
        c_opt.zero_grad()
        c_loss.backward()
        c_opt.step()
        m, sd = policy(s)
        lp_mean = normal_log_prob(samples, m.unsqueeze(0), sdt.unsqueeze(0))
        lp_std = normal_log_prob(samples, mt.unsqueeze(0), sd.unsqueeze(0))
        kl_mu = (0.5 * ((m - mt) / sdt) ** 2).sum(-1).mean()
        kl_sigma = (0.5 * ((sd / sdt) ** 2 - 1 - 2 * (sd / sdt).log())).sum(-1).mean()
        p_loss = -(w * (lp_mean + lp_std)).sum(0).mean() + alpha_mu * kl_mu + alpha_sigma * kl_sigma
        p_opt.zero_grad()
        p_loss.backward()
        p_opt.step()

    for _ in range(5):
        step()
    times = []
    for _ in range(30):
        t0 = time.perf_counter()
        step()
        times.append(time.perf_counter() - t0)
    median = statistics.median(times)
    print(f"pytorch {torch.__version__} ({threads} threads): median {median * 1e3:.2f} ms per update step, "
          f"{BATCH / median:.0f} transitions/s")


if __name__ == "__main__":
    main()
