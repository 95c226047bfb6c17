#!/usr/bin/env bash
# The learner's update against PyTorch's, side by side in one run (BENCHMARKS.md "Against
# PyTorch"): for each scenario and batch, the fused backend, candle and benches/torch_matd3.py
# (the same networks, the same MATD3 update without the action search), alternating A B C A B C
# so that the machine's drift falls on all three. One thread each. Prints a markdown table of
# the mean and median update times (ms); needs `torch` importable by python3 and a release
# build of `maca` (MACA=path/to/maca to use another).
#
#   benches/learner_vs_torch.sh [rounds (default 2)] [updates (default 200)]
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
maca="${MACA:-$here/../target/release/maca}"
rounds="${1:-2}"
updates="${2:-200}"
if ! python3 -c 'import torch' 2>/dev/null; then
  echo "torch is not importable by python3: pip install torch, then run this again" >&2
  exit 2
fi
[[ -x "$maca" ]] || { echo "no maca binary at $maca: cargo build --release --bins" >&2; exit 2; }
export RAYON_NUM_THREADS=1 OMP_NUM_THREADS=1

# scenario n obs_dim
cases=("3u1o 3 38" "4u2o 4 56")
field() { python3 -c "import json,sys; j=json.loads(sys.stdin.read()); print('%.2f' % eval(sys.argv[1]))" "$1"; }

echo "| scenario | batch | round | fused mean (median) | candle mean (median) | torch mean (median) | torch / fused |"
echo "|---|---|---|---|---|---|---|"
for c in "${cases[@]}"; do
  read -r sc n d <<<"$c"
  for b in 64 256; do
    for r in $(seq 1 "$rounds"); do
      row=()
      for backend in fused candle; do
        j="$("$maca" bench learner --scenario "$sc" --batch "$b" --backend "$backend" \
          --actor-search 0 --updates "$updates" --json)"
        row+=("$(field "j['update_ms_mean']" <<<"$j") ($(field "j['update_ms']['median']" <<<"$j"))")
        [[ $backend == fused ]] && fused_mean="$(field "j['update_ms_mean']" <<<"$j")"
      done
      j="$(python3 "$here/torch_matd3.py" --n "$n" --obs-dim "$d" --batch "$b" \
        --updates "$updates" --json 2>/dev/null)"
      torch_mean="$(field "j['mean_ms']" <<<"$j")"
      row+=("$torch_mean ($(field "j['update_ms']['median']" <<<"$j"))")
      ratio="$(python3 -c "print('%.1fx' % ($torch_mean / $fused_mean))")"
      echo "| $sc | $b | $r | ${row[0]} | ${row[1]} | ${row[2]} | $ratio |"
    done
  done
done
