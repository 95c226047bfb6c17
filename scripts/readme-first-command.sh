#!/usr/bin/env bash
# The README's first command, run as written except for a shorter --time-limit, and the files
# it promises checked. The command is read from README.md itself (the first line starting with
# `cargo run` under "## The two commands"), so this breaks when the README and the code part.
#   MACA_README_TIME_LIMIT  the time limit that replaces the README's 5m (default 20s)
set -euo pipefail
cd "$(dirname "$0")/.."
line=$(awk '/^## The two commands/ {f = 1} f && /^cargo run / {print; exit}' README.md)
[ -n "$line" ] || { echo "README.md: no line starting with 'cargo run' under '## The two commands'"; exit 1; }
cmd=${line%%#*}
case "$cmd" in
  *"--time-limit 5m"*) ;;
  *) echo "README.md's first command has no '--time-limit 5m' to shorten: update $0"; exit 1 ;;
esac
cmd=${cmd/--time-limit 5m/--time-limit ${MACA_README_TIME_LIMIT:-20s}}
out=$(printf '%s\n' "$cmd" | sed -n 's/.*--out \([^ ]*\).*/\1/p')
[ -n "$out" ] || { echo "README.md's first command names no --out"; exit 1; }
rm -rf "$out"
echo "+ $cmd"
eval "$cmd"
# What the README says the run leaves behind.
for f in eval.json curves.png trajectory-seed0.png trajectory-seed0.gif metrics.csv config.toml best tb; do
  [ -e "$out/$f" ] || { echo "the README's first command did not write $out/$f"; exit 1; }
done
python3 - "$out/eval.json" <<'PY'
import json, sys
e = json.load(open(sys.argv[1]))
for key in ("failure_rate", "mean_return", "last"):
    assert key in e, f"eval.json has no '{key}': {sorted(e)}"
print("eval.json:", ", ".join(sorted(e)))
PY
rm -rf "$out"
echo "the README's first command works as written"
