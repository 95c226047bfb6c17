# A learner and scalable rollout workers, from the image docker/build-image.sh builds (no
# registry needed), secured with TLS and a run token. The same file runs under docker-compose
# and, unchanged, as a Docker Swarm stack (docker/swarm.sh does that end to end).
#
#   docker/build-image.sh
#   docker run --rm -v "$PWD/secrets:/secrets" maca-swarm:local \
#       maca certs --out /secrets --if-missing          # CA, certificates, token (once)
#   docker-compose up -d --scale rollout-worker=4      # or: docker stack deploy -c docker-compose.yml maca
#   maca status --learner https://127.0.0.1:50051 --tls-ca secrets/ca.pem --token-file secrets/token
#   docker-compose down
#
# The secrets come from files ($MACA_SECRETS, default ./secrets): compose mounts them, Swarm
# stores them as Swarm secrets; both show them at /run/secrets/NAME. Experience travels over
# gRPC between containers. Every flag of `learner` and `rollout-worker` is also a MACA_*
# variable (see `learner --help`, `rollout-worker --help`).
version: "3.7"

services:
  learner:
    image: ${MACA_IMAGE:-maca-swarm:local}
    command: ["learner"]
    environment:
      # 0.0.0.0 inside the container: the workers reach it over the stack's network.
      MACA_LISTEN: "0.0.0.0:50051"
      MACA_SCENARIO: "${MACA_SCENARIO:-3u1o}"
      MACA_ALGO: "${MACA_ALGO:-maca}"
      MACA_OUT: "/runs/${MACA_RUN:-compose}"
      MACA_TIME_LIMIT: "${MACA_TIME_LIMIT:-1h}"
      # Restarted after a crash, it continues from its newest checkpoint.
      MACA_RESUME_IF_ANY: "true"
      MACA_TRANSPORT: "grpc"
      MACA_TOKEN_FILE: "/run/secrets/maca_token"
      MACA_TLS_CERT: "/run/secrets/maca_learner_cert"
      MACA_TLS_KEY: "/run/secrets/maca_learner_key"
      RUST_LOG: "info"
    secrets:
      - maca_token
      - maca_learner_cert
      - maca_learner_key
      - maca_ca
    # Published on the node that runs the learner (Swarm's routing mesh needs IPVS, which not
    # every host has; a single learner does not need a load balancer).
    ports:
      - target: 50051
        published: ${MACA_PORT:-50051}
        protocol: tcp
        mode: host
    volumes:
      - runs:/runs
    # A learner stopped with SIGTERM writes its final checkpoint and eval.json first.
    stop_grace_period: 2m
    healthcheck:
      test: ["CMD", "maca", "status", "--learner", "https://127.0.0.1:50051",
             "--tls-ca", "/run/secrets/maca_ca", "--token-file", "/run/secrets/maca_token"]
      interval: 5s
      timeout: 5s
      retries: 12
    deploy:
      replicas: 1
      # Workers find the learner's task by DNS, without a virtual IP (which needs IPVS too).
      endpoint_mode: dnsrr
      restart_policy:
        condition: on-failure

  rollout-worker:
    image: ${MACA_IMAGE:-maca-swarm:local}
    command: ["rollout-worker"]
    environment:
      MACA_LEARNER: "https://learner:50051"
      MACA_TLS_CA: "/run/secrets/maca_ca"
      MACA_TOKEN_FILE: "/run/secrets/maca_token"
      MACA_ENVS: "${MACA_ENVS:-8}"
      MACA_TRANSPORT: "grpc"
      RUST_LOG: "warn"
    secrets:
      - maca_token
      - maca_ca
    depends_on:
      - learner
    # Workers reconnect by themselves when the learner restarts.
    restart: unless-stopped
    deploy:
      replicas: ${MACA_WORKERS:-1}
      restart_policy:
        condition: any
        delay: 2s

secrets:
  maca_token:
    file: ${MACA_SECRETS:-./secrets}/token
  maca_learner_cert:
    file: ${MACA_SECRETS:-./secrets}/learner.pem
  maca_learner_key:
    file: ${MACA_SECRETS:-./secrets}/learner.key
  maca_ca:
    file: ${MACA_SECRETS:-./secrets}/ca.pem

volumes:
  runs:
