"""MATD3 on maca.VecEnv in one file, CleanRL style: a shared actor that sees one UAV's
observation, a centralized twin critic over every observation and action of the swarm.

    pip install ./python torch
    python python/examples/cleanrl_td3.py --scenario 3u1o --total-steps 300000

An example that a Python algorithm can train on the simulator, not a second trainer: `maca
train` is the tuned, distributed one. Every `--eval-every` swarm-steps it flies the greedy
actor on 100 held-out seeds and prints the failure rate (episodes ending in a collision) and
the mean return; flying straight scores 54 % / +96 on 3U1O.
"""

import argparse
import time

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

import maca


def mlp(n_in, n_out, hidden=256):
    return nn.Sequential(nn.Linear(n_in, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
                         nn.Linear(hidden, n_out))


class Actor(nn.Module):
    def __init__(self, obs_dim):
        super().__init__()
        self.net = mlp(obs_dim, 1, 64)

    def forward(self, obs):  # [..., D] -> [...]
        return torch.tanh(self.net(obs)).squeeze(-1)


class TwinCritic(nn.Module):
    def __init__(self, n, obs_dim):
        super().__init__()
        self.q1, self.q2 = mlp(n * obs_dim + n, 1), mlp(n * obs_dim + n, 1)

    def forward(self, obs, act):  # obs [B, N, D], act [B, N]
        x = torch.cat([obs.flatten(1), act], 1)
        return self.q1(x).squeeze(-1), self.q2(x).squeeze(-1)


def evaluate(actor, scenario, episodes=100, first_seed=1_000_000):
    """Failure rate and mean return of the greedy actor over `episodes` seeded episodes."""
    env = maca.VecEnv(scenario, num_envs=episodes, seed=first_seed)
    obs, done, results = env.reset(seed=first_seed), np.zeros(episodes, bool), {}
    while not done.all():
        with torch.no_grad():
            act = actor(torch.from_numpy(obs)).numpy()
        obs, _, _, _, infos = env.step(act)
        for ep in infos.get("episodes", []):
            if not done[ep["env"]]:
                done[ep["env"]], results[ep["env"]] = True, ep
    failed = np.mean([r["failed"] for r in results.values()])
    return 100.0 * failed, float(np.mean([r["episode_return"] for r in results.values()]))


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default="3u1o")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--num-envs", type=int, default=16)
    p.add_argument("--total-steps", type=int, default=300_000, help="swarm-steps over all envs")
    p.add_argument("--learning-starts", type=int, default=10_000)
    p.add_argument("--buffer-size", type=int, default=1_000_000)
    p.add_argument("--batch-size", type=int, default=256)
    p.add_argument("--lr", type=float, default=3e-4)
    p.add_argument("--gamma", type=float, default=0.99)
    p.add_argument("--tau", type=float, default=0.005)
    p.add_argument("--exploration-noise", type=float, default=0.1)
    p.add_argument("--policy-noise", type=float, default=0.2)
    p.add_argument("--noise-clip", type=float, default=0.5)
    p.add_argument("--policy-frequency", type=int, default=2)
    p.add_argument("--eval-every", type=int, default=50_000)
    args = p.parse_args()
    torch.manual_seed(args.seed)
    torch.set_num_threads(1)
    rng = np.random.default_rng(args.seed)

    env = maca.VecEnv(args.scenario, num_envs=args.num_envs, seed=args.seed * 1_000_000)
    E, N, D = args.num_envs, env.n_uavs, env.obs_dim
    actor, critic = Actor(D), TwinCritic(N, D)
    actor_t, critic_t = Actor(D), TwinCritic(N, D)
    actor_t.load_state_dict(actor.state_dict())
    critic_t.load_state_dict(critic.state_dict())
    actor_opt = torch.optim.Adam(actor.parameters(), lr=args.lr)
    critic_opt = torch.optim.Adam(critic.parameters(), lr=args.lr)

    cap = args.buffer_size
    buf = {"obs": np.zeros((cap, N, D), np.float32), "act": np.zeros((cap, N), np.float32),
           "rew": np.zeros(cap, np.float32), "next": np.zeros((cap, N, D), np.float32),
           "term": np.zeros(cap, np.float32)}
    size, ptr = 0, 0

    obs = env.reset(seed=args.seed * 1_000_000)
    start, steps, updates = time.time(), 0, 0
    while steps < args.total_steps:
        if steps < args.learning_starts:
            act = rng.uniform(-1, 1, (E, N)).astype(np.float32)
        else:
            with torch.no_grad():
                act = actor(torch.from_numpy(obs)).numpy()
            act = np.clip(act + rng.normal(0, args.exploration_noise, act.shape), -1, 1).astype(np.float32)
        next_obs, rew, term, trunc, infos = env.step(act)
        real_next = infos["final_obs"] if "final_obs" in infos else next_obs  # auto-reset rows
        idx = (ptr + np.arange(E)) % cap
        for key, value in (("obs", obs), ("act", act), ("rew", rew), ("next", real_next), ("term", term)):
            buf[key][idx] = value
        ptr, size, obs, steps = (ptr + E) % cap, min(size + E, cap), next_obs, steps + E

        if steps >= args.learning_starts:
            b = rng.integers(0, size, args.batch_size)
            o, a, r, o2, t = (torch.from_numpy(buf[k][b]) for k in ("obs", "act", "rew", "next", "term"))
            with torch.no_grad():
                noise = (torch.randn_like(a) * args.policy_noise).clamp(-args.noise_clip, args.noise_clip)
                a2 = (actor_t(o2) + noise).clamp(-1, 1)
                target = r + args.gamma * (1 - t) * torch.min(*critic_t(o2, a2))  # no cut on truncation
            q1, q2 = critic(o, a)
            critic_loss = F.mse_loss(q1, target) + F.mse_loss(q2, target)
            critic_opt.zero_grad()
            critic_loss.backward()
            critic_opt.step()
            updates += 1
            if updates % args.policy_frequency == 0:
                actor_loss = -critic(o, actor(o))[0].mean()
                actor_opt.zero_grad()
                actor_loss.backward()
                actor_opt.step()
                with torch.no_grad():
                    for net, tgt in ((actor, actor_t), (critic, critic_t)):
                        for p_, tp in zip(net.parameters(), tgt.parameters()):
                            tp.mul_(1 - args.tau).add_(args.tau * p_)

        if steps % args.eval_every < E:
            fail, ret = evaluate(actor, args.scenario)
            print(f"steps {steps:>8}  updates {updates:>6}  {time.time() - start:6.0f} s  "
                  f"failure {fail:5.1f} %  return {ret:+7.1f}", flush=True)


if __name__ == "__main__":
    main()
