#!/usr/bin/env bash
# Brings the compose stack up (TLS and a run token from `maca certs`) with 4 workers, checks the status shows them all training, stops
# one worker container, checks training goes on and the status drops it, and tears down.
#
#   docker/smoke.sh [debug|release]     (default: debug, which CI has built already)
set -euo pipefail
cd "$(dirname "$0")/.."
profile="${1:-debug}"
# Its own image tag: the user's maca-swarm:local (often a release build) stays as it is.
export MACA_IMAGE="maca-swarm:test-$profile"
docker/build-image.sh "$profile"
maca="target/$profile/maca"
secrets=$(mktemp -d)
export MACA_PORT="${MACA_PORT:-50061}" MACA_RUN="smoke-$$" MACA_SCENARIO=2u1o MACA_ENVS=4 \
  MACA_SECRETS="$secrets"
project="macasmoke$$"
compose() { docker-compose -p "$project" -f docker-compose.yml "$@"; }
cleanup() { compose down -v --remove-orphans >/dev/null 2>&1 || true; rm -rf "$secrets"; }
trap cleanup EXIT
url="https://127.0.0.1:$MACA_PORT"
auth=(--tls-ca "$secrets/ca.pem" --token-file "$secrets/token")
on_timeout() { compose logs --tail 30 >&2; }
# shellcheck source=docker/status-lib.sh
. docker/status-lib.sh
"$maca" certs --out "$secrets" >/dev/null
compose up -d --scale rollout-worker=4
s=$(wait_for 120 "len(s['workers']) == 4 and s['updates'] > 0")
echo "4 workers, updates $(echo "$s" | field "s['updates']")"
# The stack is secured: without the token, or in plaintext, the learner answers nothing.
if "$maca" status --learner "$url" --tls-ca "$secrets/ca.pem" >/dev/null 2>&1 ||
   "$maca" status --learner "http://127.0.0.1:$MACA_PORT" >/dev/null 2>&1; then
  echo "the learner answered a client without the token or without TLS" >&2; exit 1
fi
echo "refused without token and without TLS"
# sed, not head: head closing the pipe early would make docker-compose die of SIGPIPE,
# which pipefail turns into a failure.
victim=$(compose ps -q rollout-worker | sed -n 1p)
# `docker kill` (SIGKILL) rather than stop: restart: unless-stopped would bring it back.
docker update --restart=no "$victim" >/dev/null
docker kill "$victim" >/dev/null
u=$(echo "$s" | field "s['updates']")
s=$(wait_for 60 "len(s['workers']) == 3 and s['workers_lost'] >= 1 and s['updates'] > $u")
echo "one worker stopped: 3 workers, training goes on (updates $(echo "$s" | field "s['updates']"))"
echo "compose smoke test passed"
