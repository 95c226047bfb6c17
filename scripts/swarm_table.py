#!/usr/bin/env python3
"""The swarm family's table: trained runs (best and last policy) and the baselines at every size.

Evaluates each run's best (`RUN/best`) and last (`RUN/checkpoint`) policy zero-shot on every
`swarm-N` of --sizes, beside flying straight, E2Coop and the oracle on the same seeds, and prints
a Markdown table: per-episode failure (any UAV collided), per-UAV safety (UAVs in no
collision) and return per UAV; over runs the median and the range [min, max].

    scripts/swarm_table.py --maca target/release/maca --runs runs/s8-0 runs/s8-1 runs/s8-2 \
        --sizes 8,16,32,64 --episodes 100 --first-seed 0

Nothing here is timed: the oracle's and E2Coop's response times come from `maca eval`'s table.
"""

import argparse
import json
import statistics
import subprocess
import sys


def evaluate(maca, args, scenario, episodes, first_seed):
    cmd = [maca, *args, "--scenario", scenario, "--episodes", str(episodes),
           "--first-seed", str(first_seed), "--json"]
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    r = json.loads(out)
    n = int(scenario.split("-")[1])
    return {
        "fail": r["failure_rate"],
        "safe": r.get("per_uav_safety"),
        "ret": r["mean_return"] / n,
        "per_uav_us": r["response_time_s"]["per_uav"] * 1e6,
    }


def cell(values, key, pct):
    xs = [v[key] for v in values if v.get(key) is not None]
    if not xs:
        return "n/a"
    f = (lambda x: f"{100 * x:.1f}") if pct else (lambda x: f"{x:.1f}")
    if len(xs) == 1:
        return f(xs[0])
    return f"{f(statistics.median(xs))} [{f(min(xs))}, {f(max(xs))}]"


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--maca", default="target/release/maca")
    p.add_argument("--runs", nargs="*", default=[])
    p.add_argument("--sizes", default="8,16,32,64")
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--first-seed", type=int, default=0)
    p.add_argument("--oracle-episodes", type=int, default=None,
                   help="episodes for the oracle (slow at large N; default --episodes)")
    p.add_argument("--baselines", default="straight,e2coop-light,oracle")
    a = p.parse_args()
    sizes = [int(s) for s in a.sizes.split(",") if s]
    baselines = [b for b in a.baselines.split(",") if b]
    print("| N | policy | episode failure % | UAVs safe % | return per UAV | decision us/UAV |")
    print("|---|---|---|---|---|---|")
    for n in sizes:
        sc = f"swarm-{n}"
        for b in baselines:
            if b == "oracle":
                eps = a.oracle_episodes or a.episodes
                r = evaluate(a.maca, ["oracle"], sc, eps, a.first_seed)
                name = f"oracle ({eps} ep.)"
            else:
                r = evaluate(a.maca, ["eval", "--policy", b], sc, a.episodes, a.first_seed)
                name = b
            print(f"| {n} | {name} | {cell([r], 'fail', True)} | {cell([r], 'safe', True)} | "
                  f"{cell([r], 'ret', False)} | {r['per_uav_us']:.1f} |", flush=True)
        for which, sub in (("best", "best"), ("last", "checkpoint")):
            if not a.runs:
                continue
            rs = [evaluate(a.maca, ["eval", "--checkpoint", f"{run}/{sub}"], sc, a.episodes,
                           a.first_seed) for run in a.runs]
            print(f"| {n} | trained, {which} ({len(rs)} runs) | {cell(rs, 'fail', True)} | "
                  f"{cell(rs, 'safe', True)} | {cell(rs, 'ret', False)} | "
                  f"{statistics.median(r['per_uav_us'] for r in rs):.1f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
