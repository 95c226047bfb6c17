#!/usr/bin/env python3
"""Where a policy fails: its test episodes grouped by how far a UAV must leave its lane.

For each seed, `maca rollout --trace` flies the policy; the script reads the obstacles' spawn
points and the UAVs' lanes from the trace and computes each episode's *escape*: the largest,
over UAVs, lateral distance from the lane to the nearest point outside every obstacle's d_obs
band (obstacles entering from the right and flying west, the default). Two obstacles whose
bands overlap around a lane make a wall that needs more than d_obs of sideways flight, with
only the few steps between sensing (50 m) and contact to do it. It prints the failure rate
per escape class, the collision kinds and steps.

    python3 scripts/failure_anatomy.py --maca target/release/maca --checkpoint runs/X/best \
        --episodes 200

Only the standard library is needed.
"""

import argparse
import collections
import json
import os
import subprocess
import tempfile


def escape(y0, ys, d):
    """Lateral distance from y0 to the nearest y outside the union of [y - d, y + d]."""
    merged = []
    for a, b in sorted((y - d, y + d) for y in ys):
        if merged and a <= merged[-1][1]:
            merged[-1][1] = max(merged[-1][1], b)
        else:
            merged.append([a, b])
    for a, b in merged:
        if a < y0 < b:
            return min(y0 - a, b - y0)
    return 0.0


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--maca", default="target/release/maca", help="the maca binary")
    ap.add_argument("--checkpoint", required=True, help="a run's best/ or checkpoint/ folder")
    ap.add_argument("--episodes", type=int, default=100, help="test seeds 0..N-1")
    ap.add_argument("--scenario", help="fly this scenario instead of the checkpoint's")
    ap.add_argument("--eas", action="store_true", help="fly with EAS")
    ap.add_argument("--json", action="store_true", help="one JSON object instead of a table")
    a = ap.parse_args()

    classes = [(0.0, "none (lanes clear)"), (20.0, "<= d_obs"), (30.0, "d_obs..+10 m"),
               (40.0, "+10..+20 m"), (float("inf"), "> +20 m")]
    counts = collections.OrderedDict((name, [0, 0]) for _, name in classes)
    kinds, steps = collections.Counter(), []
    with tempfile.TemporaryDirectory() as tmp:
        trace = os.path.join(tmp, "t.json")
        for seed in range(a.episodes):
            cmd = [a.maca, "rollout", "--checkpoint", a.checkpoint, "--seed", str(seed),
                   "--trace", trace, "--json"] + (["--eas", "on"] if a.eas else [])
            if a.scenario:
                cmd += ["--scenario", a.scenario]
            run = subprocess.run(cmd, capture_output=True, text=True)
            if run.returncode != 0:
                raise SystemExit(f"{' '.join(cmd)} failed:\n{run.stderr.strip()}")
            m = json.loads(run.stdout)
            t = json.load(open(trace))
            sc = t["scenario"]
            d_obs, d_v2v = sc["safety"]["d_obs"], sc["safety"]["d_v2v"]
            first = t["steps"][0]
            ys = [o["y"] for o in first["obstacles"] if o["vx"] < 0]
            lanes = [u["plan_y"] for u in first["uavs"]]
            e = max((escape(y0, ys, d_obs) for y0 in lanes), default=0.0)
            name = next(n for lim, n in classes if e <= lim)
            failed = m["outcome"] != "cleared"
            counts[name][0] += 1
            counts[name][1] += failed
            if failed:
                v2v = m.get("min_dist_uav") is not None and m["min_dist_uav"] < d_v2v
                kinds["uav-uav" if v2v else ("uav-obstacle" if m["outcome"] == "collision"
                                              else m["outcome"])] += 1
                steps.append(m["length"])
    total = sum(c[1] for c in counts.values())
    if a.json:
        print(json.dumps({"classes": counts, "kinds": kinds, "failure_steps": sorted(steps)}))
        return
    print(f"{a.checkpoint}: {total} of {a.episodes} episodes failed"
          f" ({'with' if a.eas else 'no'} EAS)")
    print("| escape needed | episodes | failed | failure % |\n|---|---|---|---|")
    for name, (n, f) in counts.items():
        pct = f"{100.0 * f / n:.0f}" if n else "-"
        print(f"| {name} | {n} | {f} | {pct} |")
    print("collisions:", dict(kinds), "| at steps:", sorted(steps))


if __name__ == "__main__":
    main()
