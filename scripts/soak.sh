#!/usr/bin/env bash
# A long run under churn: a learner and 4 rollout workers (release binaries, gRPC, TLS and a
# run token); every 2 minutes one worker is killed with SIGKILL and started again; halfway the
# learner itself is killed with SIGKILL and restarted with --resume-if-any. Every 10 s the
# learner's RSS, open file descriptors, updates, env steps and workers are sampled into
# OUT/samples.csv; at the end the learner stops with SIGTERM and OUT/summary.txt says what was
# bounded and what was lost.
#
#   scripts/soak.sh [MINUTES] [OUT]      (default: 30 minutes, runs/soak-<time>)
set -euo pipefail
cd "$(dirname "$0")/.."
minutes="${1:-30}"
out="${2:-runs/soak-$(date +%s)}"
bin=target/release
for b in learner rollout-worker maca; do
  [ -x "$bin/$b" ] || { echo "build first: cargo build --release --bins" >&2; exit 1; }
done
mkdir -p "$out"
out=$(cd "$out" && pwd)
"$bin/maca" certs --out "$out/secrets" --if-missing >/dev/null
run="$out/run"
auth=(--tls-ca "$out/secrets/ca.pem" --token-file "$out/secrets/token")
pids=()
cleanup() { kill -9 "${pids[@]}" "${lpid:-}" 2>/dev/null || true; }
trap cleanup EXIT

# The learner keeps its port across its restart, so the workers find it again.
start_learner() {
  "$bin/learner" --listen "${listen:-127.0.0.1:0}" --addr-file "$out/addr" --out "$run" \
    --scenario 3u1o --time-limit "$((minutes + 10))m" --checkpoint-every 30s \
    --eval-every 60s --tls-cert "$out/secrets/learner.pem" \
    --tls-key "$out/secrets/learner.key" --token-file "$out/secrets/token" \
    --resume-if-any >>"$out/learner.log" 2>&1 &
  lpid=$!
  for _ in $(seq 1 300); do [ -s "$out/addr" ] && break; sleep 0.1; done
  listen=$(cat "$out/addr")
}
start_worker() { # start_worker K
  "$bin/rollout-worker" --learner "https://$listen" --envs 4 --host "w$1" "${auth[@]}" \
    --max-backoff 1s >>"$out/worker-$1.log" 2>&1 &
  pids[$1]=$!
}
status() { "$bin/maca" status --learner "https://$listen" "${auth[@]}" --json 2>/dev/null; }
field() { python3 -c "import json,sys; s=json.load(sys.stdin); print($1)"; }

rm -f "$out/addr"
start_learner
for k in 0 1 2 3; do start_worker "$k"; done
echo "t_s,learner_rss_mib,learner_fds,updates,env_steps,workers,workers_lost,learner_restarts" \
  >"$out/samples.csv"
t0=$SECONDS
next_kill=120
victim=0
learner_killed=no
restarts=0
lost_updates=""
last_ck_updates=0
while [ $((SECONDS - t0)) -lt $((minutes * 60)) ]; do
  t=$((SECONDS - t0))
  if [ "$t" -ge "$next_kill" ]; then
    kill -9 "${pids[$victim]}" 2>/dev/null || true
    wait "${pids[$victim]}" 2>/dev/null || true
    start_worker "$victim"
    echo "t=${t}s: killed and restarted worker w$victim"
    victim=$(((victim + 1) % 4))
    next_kill=$((next_kill + 120))
  fi
  if [ "$learner_killed" = no ] && [ "$t" -ge $((minutes * 30)) ]; then
    before=$(status | field "s['updates']" || echo 0)
    ck=$(cat "$run/checkpoint/LATEST" 2>/dev/null || echo none)
    kill -9 "$lpid"; wait "$lpid" 2>/dev/null || true
    start_learner
    restarts=$((restarts + 1))
    learner_killed=yes
    # The resumed learner starts from the newest checkpoint, named after its update count.
    after=$((10#${ck#step-}))
    lost_updates=$((before - after))
    echo "t=${t}s: killed the learner at update $before; resumed from $ck at update $after"
  fi
  rss=$(awk '/VmRSS/ {print $2 / 1024}' "/proc/$lpid/status")
  fds=$(ls "/proc/$lpid/fd" | wc -l)
  if s=$(status); then
    echo "$t,$rss,$fds,$(echo "$s" | field "s['updates']"),$(echo "$s" | field "s['env_steps']"),$(echo "$s" | field "len(s['workers'])"),$(echo "$s" | field "s['workers_lost']"),$restarts" \
      >>"$out/samples.csv"
  fi
  sleep 10
done
final=$(status)
kill -TERM "$lpid"
wait "$lpid" || { echo "the learner did not exit cleanly" >&2; exit 1; }
kill -TERM "${pids[@]}" 2>/dev/null || true
python3 - "$out" "$lost_updates" <<'EOF' | tee "$out/summary.txt"
import csv, sys, json, os
out, lost = sys.argv[1], sys.argv[2]
rows = list(csv.DictReader(open(os.path.join(out, "samples.csv"))))
warm = [r for r in rows if int(r["t_s"]) >= 120] or rows
rss = [float(r["learner_rss_mib"]) for r in warm]
fds = [int(r["learner_fds"]) for r in warm]
steps = [int(r["env_steps"]) for r in rows]
print(f"samples: {len(rows)} over {rows[-1]['t_s']} s")
print(f"learner RSS after 2 min: {min(rss):.0f}-{max(rss):.0f} MiB (first {rss[0]:.0f}, last {rss[-1]:.0f})")
print(f"learner fds after 2 min: {min(fds)}-{max(fds)}")
print(f"updates at the end: {rows[-1]['updates']}, env steps {rows[-1]['env_steps']}")
print(f"workers lost (killed, then replaced): {rows[-1]['workers_lost']}, connected at the end: {rows[-1]['workers']}")
print(f"learner SIGKILLed once; updates lost on resume: {lost} (checkpoint every 30 s)")
ev = json.load(open(os.path.join(out, "run", "eval.json")))
print(f"final eval.json: failure {ev['failure_rate']:.2f}, return {ev['mean_return']:.1f}")
EOF
