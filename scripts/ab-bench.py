#!/usr/bin/env python3
"""Side-by-side benchmarks of two `maca` release binaries, A B A B (the machines here are
noisy: only ratios within one run mean anything).

    scripts/ab-bench.py OLD_MACA NEW_MACA [--rounds 2] [--scenario 3u1o]

Runs, per round and binary: `bench env`, `bench decision`, `bench learner` (fused and candle,
batch 64, no action search so that both backends compute the same update) and `bench
transport`, and prints one table of medians with the ratio NEW / OLD (above 1 = NEW faster for
rates, slower for times). Prints the commands it ran, for BENCHMARKS.md.
"""

import argparse
import json
import statistics
import subprocess
import sys


def cases(scenario):
    """(name, args, [(label, path into the JSON, unit, higher is better)])."""
    return [
        ("env", ["bench", "env", "--scenario", scenario, "--repeats", "5", "--json"],
         [("env swarm-steps/s", ["swarm_steps_per_s", "median"], "1/s", True),
          ("env pool swarm-steps/s", ["pool", "swarm_steps_per_s", "median"], "1/s", True)]),
        ("decision", ["bench", "decision", "--scenario", scenario, "--episodes", "100", "--json"],
         [("decision per UAV", ["per_uav_us", "median"], "us", False)]),
        ("learner fused", ["bench", "learner", "--scenario", scenario, "--batch", "64",
                           "--backend", "fused", "--actor-search", "0", "--updates", "150",
                           "--json"],
         [("update fused, median", ["update_ms", "median"], "ms", False),
          ("update fused, min", ["update_ms", "min"], "ms", False)]),
        ("learner candle", ["bench", "learner", "--scenario", scenario, "--batch", "64",
                            "--backend", "candle", "--actor-search", "0", "--updates", "100",
                            "--json"],
         [("update candle, median", ["update_ms", "median"], "ms", False),
          ("update candle, min", ["update_ms", "min"], "ms", False)]),
        ("transport", ["bench", "transport", "--scenario", scenario, "--repeats", "3",
                       "--seconds", "1", "--broadcasts", "200", "--json"],
         [("ingest gRPC transitions/s", ["grpc", "transitions_per_s", "median"], "1/s", True),
          ("ingest shm transitions/s", ["shm", "transitions_per_s", "median"], "1/s", True),
          ("broadcast gRPC p50", ["broadcast_latency_us", "grpc", "p50"], "us", False),
          ("broadcast shm p50", ["broadcast_latency_us", "shm", "p50"], "us", False)]),
    ]


def dig(obj, path):
    for key in path:
        obj = obj[key]
    return float(obj)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("old")
    ap.add_argument("new")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--scenario", default="3u1o")
    a = ap.parse_args()
    got = {}
    for r in range(a.rounds):
        for tag, binary in (("old", a.old), ("new", a.new)):
            for name, args, metrics in cases(a.scenario):
                print(f"round {r + 1} {tag}: {binary} {' '.join(args)}", file=sys.stderr)
                out = subprocess.run([binary] + args, capture_output=True, text=True, check=True)
                report = json.loads(out.stdout)
                for label, path, unit, higher in metrics:
                    got.setdefault((label, unit, higher), {"old": [], "new": []})[tag].append(
                        dig(report, path))
    print(f"| measure | old, each run | new, each run | new / old (medians of {a.rounds}) |")
    print("|---|---|---|---|")
    for (label, unit, higher), v in got.items():
        old, new = statistics.median(v["old"]), statistics.median(v["new"])
        ratio = new / old if old else float("nan")
        better = "higher is better" if higher else "lower is better"
        each = lambda xs: ", ".join(f"{x:.3g}" for x in xs)
        print(f"| {label} ({unit}, {better}) | {each(v['old'])} | {each(v['new'])} | {ratio:.2f} |")


if __name__ == "__main__":
    main()
