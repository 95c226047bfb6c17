"""Speed of the simulator from Python (BENCHMARKS.md, "From Python").

    python python/examples/bench.py --json            # after pip install ./python

VecEnv: swarm-steps/s of `num_envs` environments with uniform random actions drawn by numpy
every step (the hand-off both ways included), median (min-max) over windows after a warm-up.
ParallelEnv: microseconds per `step(dict)`, beside the bare compiled step and a one-environment
VecEnv, so the cost of the PettingZoo layer shows. With `--maca PATH` the Rust-side
`maca bench env` runs in the same process tree for a side-by-side ratio.
"""

import argparse
import json
import subprocess
import time

import numpy as np

import maca


def windows(step, repeats, window_s):
    """Calls per second of `step`, one value per window (after one warm-up window)."""
    rates = []
    for k in range(repeats + 1):
        n, t0 = 0, time.perf_counter()
        while True:
            for _ in range(64):
                step()
            n += 64
            dt = time.perf_counter() - t0
            if dt >= window_s:
                break
        if k > 0:
            rates.append(n / dt)
    return np.array(rates)


def summary(rates, scale=1.0):
    r = rates * scale
    return {"median": float(np.median(r)), "min": float(r.min()), "max": float(r.max())}


def bench_vecenv(scenario, num_envs, repeats, window_s, predrawn):
    env = maca.VecEnv(scenario, num_envs=num_envs, seed=0)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    shape = (num_envs, env.n_uavs)
    table = rng.uniform(-1, 1, size=(256, *shape)).astype(np.float32)
    i = [0]

    def step_drawn():
        env.step(rng.uniform(-1.0, 1.0, size=shape).astype(np.float32))

    def step_table():
        i[0] = (i[0] + 1) & 255
        env.step(table[i[0]])

    rates = windows(step_table if predrawn else step_drawn, repeats, window_s)
    return summary(rates, num_envs)


def bench_parallel(scenario, repeats, window_s):
    env = maca.parallel_env(scenario)
    rng = np.random.default_rng(0)
    acts = [
        {a: rng.uniform(-1, 1, size=1).astype(np.float32) for a in env.possible_agents}
        for _ in range(256)
    ]
    joint = [np.stack([d[a][0] for a in env.possible_agents]) for d in acts]
    i = [0]
    seed = [0]

    def step_pz():
        if not env.agents:
            seed[0] += 1
            env.reset(seed=seed[0])
        i[0] = (i[0] + 1) & 255
        env.step(acts[i[0]])

    raw = env._env

    def step_raw():
        if raw.outcome is not None:
            seed[0] += 1
            raw.reset(seed[0])
        i[0] = (i[0] + 1) & 255
        raw.step(joint[i[0]])

    venv = maca.VecEnv(scenario, num_envs=1)
    vjoint = [j.reshape(1, -1) for j in joint]

    def step_vec1():
        i[0] = (i[0] + 1) & 255
        venv.step(vjoint[i[0]])

    env.reset(seed=0)
    raw.reset(0)
    out = {}
    for name, f in [("parallel_env_step_us", step_pz), ("compiled_env_step_us", step_raw),
                    ("vecenv1_step_us", step_vec1)]:
        r = windows(f, repeats, window_s)
        out[name] = summary(1e6 / r)
    return out


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default="3u1o")
    p.add_argument("--envs", type=int, default=64)
    p.add_argument("--repeats", type=int, default=9)
    p.add_argument("--window-s", type=float, default=0.3)
    p.add_argument("--maca", help="path of the maca binary, to run `maca bench env` beside")
    p.add_argument("--json", action="store_true")
    a = p.parse_args()
    res = {
        "scenario": a.scenario,
        "num_envs": a.envs,
        "vecenv_swarm_steps_per_s": bench_vecenv(a.scenario, a.envs, a.repeats, a.window_s, False),
        "vecenv_predrawn_swarm_steps_per_s": bench_vecenv(a.scenario, a.envs, a.repeats, a.window_s, True),
        **bench_parallel(a.scenario, a.repeats, a.window_s),
    }
    if a.maca:
        rust = json.loads(subprocess.run(
            [a.maca, "bench", "env", "--scenario", a.scenario, "--envs", str(a.envs), "--json"],
            check=True, capture_output=True, text=True).stdout)
        res["rust_bench_env"] = rust
    if a.json:
        print(json.dumps(res, indent=1))
        return
    v, t = res["vecenv_swarm_steps_per_s"], res["vecenv_predrawn_swarm_steps_per_s"]
    print(f"{a.scenario} VecEnv({a.envs}), actions drawn by numpy each step: "
          f"{v['median'] / 1e6:.2f} M swarm-steps/s ({v['min'] / 1e6:.2f}-{v['max'] / 1e6:.2f})")
    print(f"  pre-drawn actions: {t['median'] / 1e6:.2f} M swarm-steps/s")
    for k in ("parallel_env_step_us", "compiled_env_step_us", "vecenv1_step_us"):
        print(f"  {k}: {res[k]['median']:.2f} us ({res[k]['min']:.2f}-{res[k]['max']:.2f})")
    if a.maca:
        print("  maca bench env:", json.dumps(res["rust_bench_env"]))


if __name__ == "__main__":
    main()
