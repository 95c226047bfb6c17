#!/usr/bin/env bash
# Deploys docker-compose.yml, unchanged, as a Docker Swarm stack on this engine and checks what
# an operator relies on: a learner and 4 workers train over TLS with the run token (Swarm
# secrets), a killed worker task is replaced by Swarm and shows up in the status again, and the
# stack comes down cleanly. A single-node swarm is initialised for the test and left again
# (only if this script initialised it).
#
#   docker/swarm.sh [debug|release]     (default: debug, which CI has built already)
set -euo pipefail
cd "$(dirname "$0")/.."
profile="${1:-debug}"
# Its own image tag: the user's maca-swarm:local (often a release build) stays as it is.
export MACA_IMAGE="maca-swarm:test-$profile"
docker/build-image.sh "$profile"
maca="target/$profile/maca"
stack="macaswarm$$"
secrets=$(mktemp -d)
export MACA_PORT="${MACA_PORT:-50071}" MACA_RUN="swarm-$$" MACA_SCENARIO=2u1o MACA_ENVS=4 \
  MACA_SECRETS="$secrets" MACA_WORKERS=4
url="https://127.0.0.1:$MACA_PORT"
auth=(--tls-ca "$secrets/ca.pem" --token-file "$secrets/token")
joined=no
if [ "$(docker info --format '{{.Swarm.LocalNodeState}}')" != "active" ]; then
  # Advertise the address of the default route (a loopback one leaves the overlay unusable).
  addr=$(ip -4 route get 1.1.1.1 2>/dev/null | awk '{for (i = 1; i < NF; i++) if ($i == "src") print $(i + 1)}')
  docker swarm init ${addr:+--advertise-addr "$addr"} >/dev/null
  joined=yes
fi
cleanup() {
  docker stack rm "$stack" >/dev/null 2>&1 || true
  # Services, then networks and secrets, go asynchronously.
  for _ in $(seq 1 30); do
    [ -z "$(docker ps -q -f "label=com.docker.stack.namespace=$stack")" ] && break
    sleep 1
  done
  if [ "$joined" = yes ]; then docker swarm leave --force >/dev/null 2>&1 || true; fi
  rm -rf "$secrets"
}
trap cleanup EXIT
on_timeout() {
  docker stack ps "$stack" --no-trunc >&2 || true
  docker service logs --tail 30 "${stack}_learner" >&2 || true
}
# shellcheck source=docker/status-lib.sh
. docker/status-lib.sh
"$maca" certs --out "$secrets" >/dev/null
docker stack deploy -c docker-compose.yml "$stack" >/dev/null
s=$(wait_for 180 "len(s['workers']) == 4 and s['updates'] > 0")
echo "swarm: 4 worker tasks training, updates $(echo "$s" | field "s['updates']")"
if "$maca" status --learner "$url" --tls-ca "$secrets/ca.pem" >/dev/null 2>&1; then
  echo "the learner answered a client without the token" >&2; exit 1
fi
# Kill one worker task's container: Swarm starts a new task, which registers again.
victim=$(docker ps -q -f "label=com.docker.swarm.service.name=${stack}_rollout-worker" | sed -n 1p)
docker kill "$victim" >/dev/null
s=$(wait_for 120 "s['workers_lost'] >= 1 and len(s['workers']) == 4")
echo "swarm replaced the killed task: 4 workers again, $(echo "$s" | field "s['workers_lost']") lost"
# Scaling works as with compose.
docker service scale -d "${stack}_rollout-worker=2" >/dev/null
s=$(wait_for 120 "len(s['workers']) == 2")
echo "scaled to 2 workers"
echo "swarm stack test passed"
