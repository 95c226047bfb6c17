# Sourced by docker/smoke.sh and docker/swarm.sh: polling the learner's status.
# Needs $maca, $url, the array auth=(...), and a function `on_timeout` that prints diagnostics.

field() { python3 -c "import json,sys; s=json.load(sys.stdin); print($1)"; }

wait_for() { # wait_for SECONDS PYTHON-EXPR-ON-s: prints the status once the expression holds
  local end=$((SECONDS + $1))
  while [ $SECONDS -lt $end ]; do
    if s=$("$maca" status --learner "$url" "${auth[@]}" --json 2>/dev/null) && \
       [ "$(echo "$s" | field "$2")" = "True" ]; then echo "$s"; return 0; fi
    sleep 1
  done
  echo "timed out waiting for: $2" >&2
  on_timeout
  return 1
}
