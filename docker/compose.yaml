# Redis + the API + a scalable worker service:
#   docker compose -f docker/compose.yaml up -d --build --scale worker=3
#   podman-compose -f docker/compose.yaml up -d          # the image built first: make container-image
# The API only enqueues; each worker replica loads the model once and consumes that model's queue.
# `make test-containers` (tests/containers/) brings this file up with podman-compose and tests it through the
# SDK; docs/containers.md says what was measured. Settings below read ${VARIABLES} from the environment.
name: wavediff

x-app: &app
  build:
    context: ..
    dockerfile: docker/Dockerfile
  image: ${WAVEDIFF_IMAGE:-wavediff:cpu}
  # A PID 1 that forwards SIGTERM (the worker drains) and reaps the upload sandbox's children.
  init: true
  # Nothing is written outside /tmp (the image's TMPDIR, numba's cache, the worker's heartbeat file).
  read_only: true
  tmpfs:
    - /tmp
  depends_on:
    redis:
      condition: service_healthy
  restart: unless-stopped

services:
  redis:
    # Any Redis >= 7; `redis-server` of the wavediff image serves too (WAVEDIFF_REDIS_IMAGE=wavediff:cpu,
    # as the tests do where no registry is reachable).
    image: ${WAVEDIFF_REDIS_IMAGE:-redis:7-alpine}
    # AOF on the named volume with fsync on every write, so accepted jobs survive a Redis restart; memory
    # bounded, and never evicting a job. Not published: only the API and the workers reach it, on the
    # project's network (hence protected mode off, which the official image does too).
    command: ["redis-server", "--dir", "/data", "--appendonly", "yes", "--appendfsync", "always",
              "--maxmemory", "${WAVEDIFF_REDIS_MAXMEMORY:-2gb}", "--maxmemory-policy", "noeviction",
              "--protected-mode", "no"]
    volumes:
      - redis-data:/data
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      timeout: 3s
      retries: 10
    restart: unless-stopped

  api:
    <<: *app
    command: ["wavediff", "serve", "--host", "0.0.0.0", "--port", "8000", "--redis-url", "redis://redis:6379/0"]
    ports:
      # HOST_PORT or ADDRESS:HOST_PORT (the tests publish on 127.0.0.1 and a free port)
      - "${WAVEDIFF_PUBLISH:-8000}:8000"
    environment:
      WAVEDIFF_MODEL: ${WAVEDIFF_MODEL:-}  # a checkpoint folder inside the container; empty = bundled
      WAVEDIFF_API_KEY: ${WAVEDIFF_API_KEY:-}
      WAVEDIFF_MAX_QUEUE: ${WAVEDIFF_MAX_QUEUE:-256}
    healthcheck:
      test: ["CMD", "python3", "-c", "import urllib.request as u; u.urlopen('http://127.0.0.1:8000/healthz', timeout=2)"]
      interval: 10s
      timeout: 3s
      retries: 5
      start_period: 20s

  worker:
    <<: *app
    command: ["wavediff", "worker", "--redis-url", "redis://redis:6379/0", "--heartbeat-file", "/tmp/wavediff-worker.alive"]
    environment:
      WAVEDIFF_MODEL: ${WAVEDIFF_MODEL:-}
      WAVEDIFF_THREADS: ${WAVEDIFF_THREADS:-2}  # torch threads per replica
      # A killed replica's running job is re-run by another after this long without its heartbeats.
      WAVEDIFF_RECLAIM_IDLE_MS: ${WAVEDIFF_RECLAIM_IDLE_MS:-30000}
    # SIGTERM drains: the running batch may finish (or is handed back) before the container is killed.
    stop_grace_period: 90s
    healthcheck:
      test: ["CMD", "python3", "-c", "import os, sys, time; sys.exit(time.time() - os.path.getmtime('/tmp/wavediff-worker.alive') > 30)"]
      interval: 10s
      timeout: 3s
      retries: 3
      start_period: 120s
    deploy:
      mode: replicated  # podman-compose reads `replicas` only with the mode given
      replicas: 2

volumes:
  redis-data:
