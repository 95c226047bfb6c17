#!/usr/bin/env python3
"""One MATD3 update in PyTorch with the networks and schedule of `maca train`'s default,
timed the way `maca bench learner` times ours (BENCHMARKS.md "Against PyTorch").

What one update is (the same as the fused backend with `actor_search = 0`):
- the twin critics, `n (obs_dim + 1) + 2 n -> 256 -> 256 -> 1` on the joint observation, the
  joint action and the presence flags, one Adam step on both, against
  `y = r + gamma (1 - terminated) min_k Q'_k(s', clip(mu'(o') + clip(N(0, 0.2^2), +-0.5)))`;
- every second update the actor (`obs_dim -> 256 -> 256 -> 1`, tanh): agent i's term is the
  first critic at the replayed joint action with a_i replaced by mu(o_i) (MADDPG), one Adam
  step, then the soft target updates (tau 0.005) of the actor and both critics.
Batches are drawn from 20,000 random transitions held in tensors. One thread
(`torch.set_num_threads(1)`), as `maca` runs its learner. The median, minimum and maximum are
over `--updates` updates after 5 warm-up ones, and the mean beside them (the distribution is
bimodal: every second update carries the actor step).

    python3 benches/torch_matd3.py --n 3 --obs-dim 38 --batch 64 --updates 200 --json
"""

import argparse
import json
import statistics
import time

import torch
from torch import nn


def mlp(inp, hidden, out_tanh):
    layers = [nn.Linear(inp, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
              nn.Linear(hidden, 1)]
    if out_tanh:
        layers.append(nn.Tanh())
    return nn.Sequential(*layers)


class Matd3:
    def __init__(self, n, dim, hidden, lr_actor=1e-4, lr_critic=3e-4):
        self.n, self.dim = n, dim
        width = n * (dim + 1) + 2 * n
        self.actor = mlp(dim, hidden, True)
        self.critics = nn.ModuleList([mlp(width, hidden, False) for _ in range(2)])
        self.target_actor = mlp(dim, hidden, True)
        self.target_critics = nn.ModuleList([mlp(width, hidden, False) for _ in range(2)])
        self.target_actor.load_state_dict(self.actor.state_dict())
        self.target_critics.load_state_dict(self.critics.state_dict())
        for p in list(self.target_actor.parameters()) + list(self.target_critics.parameters()):
            p.requires_grad_(False)
        self.opt_actor = torch.optim.Adam(self.actor.parameters(), lr=lr_actor)
        self.opt_critic = torch.optim.Adam(self.critics.parameters(), lr=lr_critic)
        self.updates = 0

    def joint(self, obs, act):
        """Critic input for joint observations [B, n, d] and actions [..., B, n]."""
        lead = act.shape[:-2]
        b = obs.shape[0]
        flags = torch.ones(*lead, b, 2 * self.n)
        o = obs.reshape(b, -1).expand(*lead, b, self.n * self.dim)
        return torch.cat([o, act, flags], dim=-1)

    def update(self, obs, act, rew, next_obs, term, gamma=0.99, tau=0.005):
        n = self.n
        with torch.no_grad():
            eps = (torch.randn(next_obs.shape[0], n) * 0.2).clamp(-0.5, 0.5)
            next_a = (self.target_actor(next_obs).squeeze(-1) + eps).clamp(-1.0, 1.0)
            x = self.joint(next_obs, next_a)
            q_next = torch.min(self.target_critics[0](x), self.target_critics[1](x)).squeeze(-1)
            y = rew + gamma * (1.0 - term) * q_next
        x = self.joint(obs, act)
        critic_loss = sum(((c(x).squeeze(-1) - y) ** 2).mean() for c in self.critics)
        self.opt_critic.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.opt_critic.step()
        self.updates += 1
        if self.updates % 2 != 0:
            return
        # MADDPG: agent i's action from the actor, the others' from replay; no critic
        # weight gradients (the critic is only differentiated through its input).
        for p in self.critics[0].parameters():
            p.requires_grad_(False)
        mu = self.actor(obs).squeeze(-1)  # [B, n]
        eye = torch.eye(n).unsqueeze(1)  # [n, 1, n]
        mixed = act.unsqueeze(0) * (1.0 - eye) + mu.unsqueeze(0) * eye  # [n, B, n]
        actor_loss = -self.critics[0](self.joint(obs, mixed)).mean()
        self.opt_actor.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.opt_actor.step()
        for p in self.critics[0].parameters():
            p.requires_grad_(True)
        with torch.no_grad():
            for net, target in ((self.actor, self.target_actor),
                                (self.critics, self.target_critics)):
                torch._foreach_lerp_(list(target.parameters()), list(net.parameters()), tau)


def spread(xs):
    return {"median": statistics.median(xs), "min": min(xs), "max": max(xs)}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=3, help="UAVs (3 for 3U1O, 4 for 4U2O)")
    ap.add_argument("--obs-dim", type=int, default=38, help="observation values per UAV "
                    "(38 for 3U1O, 56 for 4U2O)")
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--hidden", type=int, default=256)
    ap.add_argument("--updates", type=int, default=200)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(2)
    n, d, size = args.n, args.obs_dim, 20_000
    replay = {
        "obs": torch.randn(size, n, d), "act": torch.rand(size, n) * 2 - 1,
        "rew": torch.randn(size), "next_obs": torch.randn(size, n, d),
        "term": (torch.rand(size) < 0.02).float(),
    }
    agent = Matd3(n, d, args.hidden)
    times = []
    for k in range(5 + args.updates):
        # Sampling is outside the timing, as in `maca bench learner`.
        idx = torch.randint(0, size, (args.batch,))
        batch = {key: v[idx] for key, v in replay.items()}
        start = time.perf_counter()
        agent.update(**batch)
        if k >= 5:
            times.append((time.perf_counter() - start) * 1e3)
    mean = statistics.fmean(times)
    report = {
        "framework": f"torch {torch.__version__}", "n_uavs": n, "obs_dim": d,
        "batch": args.batch, "threads": args.threads, "update_ms": spread(times),
        "mean_ms": mean, "updates_per_s": 1e3 / mean,
    }
    if args.json:
        print(json.dumps(report))
    else:
        s = report["update_ms"]
        print(f"torch MATD3 n={n} d={d} batch {args.batch}: update {s['median']:.3f} ms median "
              f"(min {s['min']:.3f}, max {s['max']:.3f}), mean {mean:.3f} ms, "
              f"{report['updates_per_s']:.0f} updates/s, {args.threads} thread(s)")


if __name__ == "__main__":
    main()
