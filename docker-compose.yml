# A learner and scalable rollout workers, from the image docker/build-image.sh builds (no
# registry needed):
#
#   docker/build-image.sh
#   docker-compose up -d --scale rollout-worker=4
#   maca status --learner http://127.0.0.1:50051
#   docker-compose down
#
# Experience travels over gRPC between containers. Every flag of `learner` and
# `rollout-worker` is also a MACA_* variable (see `learner --help`, `rollout-worker --help`).
version: "3.7"

services:
  learner:
    image: maca-swarm:local
    command: ["learner"]
    environment:
      MACA_LISTEN: "0.0.0.0:50051"
      MACA_SCENARIO: "${MACA_SCENARIO:-3u1o}"
      MACA_ALGO: "${MACA_ALGO:-maca}"
      MACA_OUT: "/runs/${MACA_RUN:-compose}"
      MACA_TIME_LIMIT: "${MACA_TIME_LIMIT:-1h}"
      MACA_TRANSPORT: "grpc"
      RUST_LOG: "info"
    ports:
      - "${MACA_PORT:-50051}:50051"
    volumes:
      - runs:/runs
    # A learner stopped with SIGTERM writes its final checkpoint and eval.json first.
    stop_grace_period: 2m
    healthcheck:
      test: ["CMD", "maca", "status", "--learner", "http://127.0.0.1:50051"]
      interval: 5s
      timeout: 5s
      retries: 12

  rollout-worker:
    image: maca-swarm:local
    command: ["rollout-worker"]
    environment:
      MACA_LEARNER: "http://learner:50051"
      MACA_ENVS: "${MACA_ENVS:-8}"
      MACA_TRANSPORT: "grpc"
      RUST_LOG: "warn"
    depends_on:
      - learner
    # Workers reconnect by themselves when the learner restarts.
    restart: unless-stopped

volumes:
  runs:
