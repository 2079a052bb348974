# vgiga evaluation: the server, an Envoy proxy in front of it, and the clutter-removal
# benchmark run against it through the API.
#
#   docker compose -f deploy/docker-compose.yml up --build              (from the repo root)
#
# The report lands in deploy/reports/<scene>/ (report.md, summary.json, table.md, ...).
# More replicas: add `--scale server=3`; Envoy balances every request, REST and gRPC.
# Knobs (environment or a deploy/.env file), with their defaults:
#   VGIGA_MODELS_DIR=../models  model repository on the host (models/<name>/<version>/)
#   VGIGA_CONTROL_TOKEN=        token for POST /models/<name>/reload (empty: reload off)
#   VGIGA_TORCH_THREADS=2       torch threads per replica: keep replicas x threads <= the
#                               host's CPUs with --scale (0 = torch's default, all cores)
#   VGIGA_EVAL_SCENE=pile  VGIGA_EVAL_ROUNDS=20  VGIGA_EVAL_SEED=0  (over gRPC, via the proxy)
#   VGIGA_UID=1000  VGIGA_GID=1000  the user the containers run as: reads models/, writes
#                                   the report (set them to $(id -u) and $(id -g))
#   VGIGA_HTTP_PUBLISH=8000  VGIGA_GRPC_PUBLISH=50051  host ports of the proxy
#   TORCH_INDEX_URL, TORCH_VERSION  build arguments of the service image (CUDA torch)
# See docs/deployment.md.
name: vgiga

services:
  server:
    image: vgiga-service:0.1.0
    build:
      context: ..
      dockerfile: deploy/service.Dockerfile
      args:
        TORCH_VERSION: ${TORCH_VERSION:-2.13.0}
        TORCH_INDEX_URL: ${TORCH_INDEX_URL:-https://download.pytorch.org/whl/cpu}
    command: ["vgiga", "serve", "--models", "/models", "--http-port", "8000", "--grpc-port", "50051"]
    environment:
      VGIGA_CONTROL_TOKEN: ${VGIGA_CONTROL_TOKEN:-}
      # Each replica would otherwise take every host core, and N replicas fight over them.
      VGIGA_TORCH_THREADS: ${VGIGA_TORCH_THREADS:-2}
      # Clients that connect to a replica directly re-resolve and rebalance at least this
      # often; behind Envoy every request is balanced anyway.
      VGIGA_GRPC_MAX_CONNECTION_AGE_S: "60"
      VGIGA_DRAIN_TIMEOUT_S: "20"
    volumes:
      - type: bind
        source: ${VGIGA_MODELS_DIR:-../models}
        target: /models
        read_only: true
    # As you (like `evaluate`): reads model files that only you may read (a private umask).
    user: "${VGIGA_UID:-1000}:${VGIGA_GID:-1000}"
    # No published ports: replicas (--scale) are reached through the proxy only, by the
    # name its config uses for them (the headless Service's name in Kubernetes).
    expose: ["8000", "50051"]
    networks:
      default:
        aliases: [vgiga-pods]
    healthcheck:
      test: ["CMD", "python", "/opt/vgiga/deploy/probe.py", "http://127.0.0.1:8000/healthz"]
      interval: 10s
      timeout: 3s
      retries: 3
      start_period: 120s
    # Longer than VGIGA_DRAIN_TIMEOUT_S, so that in-flight requests finish before SIGKILL.
    stop_grace_period: 30s
    restart: unless-stopped

  proxy:
    image: envoyproxy/envoy:v1.40.0
    # No hot restart: a restarted container is a new Envoy (and needs no shared memory).
    command: ["envoy", "-c", "/etc/envoy/envoy.yaml", "--disable-hot-restart", "--log-level", "warn"]
    volumes:
      - type: bind
        source: ./envoy/envoy.yaml
        target: /etc/envoy/envoy.yaml
        read_only: true
    ports:
      - "${VGIGA_HTTP_PUBLISH:-8000}:8000"
      - "${VGIGA_GRPC_PUBLISH:-50051}:50051"
    depends_on:
      server:
        condition: service_healthy
    restart: unless-stopped

  evaluate:
    image: vgiga-harness:0.1.0
    build:
      context: ..
      dockerfile: deploy/harness.Dockerfile
    # Starts the benchmark once a replica is ready through the proxy (model loaded). gRPC,
    # so that the proxy's per-request balancing over the replicas is what gets measured.
    command:
      - python
      - /opt/vgiga/deploy/probe.py
      - --wait
      - "600"
      - http://proxy:8000/readyz
      - --
      - vgiga
      - evaluate
      - --server
      - proxy:50051
      - --grpc
      - --scene
      - ${VGIGA_EVAL_SCENE:-pile}
      - --rounds
      - ${VGIGA_EVAL_ROUNDS:-20}
      - --seeds
      - ${VGIGA_EVAL_SEED:-0}
      - --out
      - /reports/${VGIGA_EVAL_SCENE:-pile}
    user: "${VGIGA_UID:-1000}:${VGIGA_GID:-1000}"
    volumes:
      - type: bind
        source: ./reports
        target: /reports
    depends_on:
      proxy:
        condition: service_started
    restart: "no"
