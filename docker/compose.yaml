# Redis + the API + a scalable worker service:
#   docker compose -f docker/compose.yaml up --build --scale worker=3
# The API only enqueues; each worker replica loads the model once and consumes that model's queue.
name: wavediff

x-app: &app
  build:
    context: ..
    dockerfile: docker/Dockerfile
  image: wavediff:cpu
  environment:
    WAVEDIFF_REDIS_URL: redis://redis:6379/0
    WAVEDIFF_MODEL: ${WAVEDIFF_MODEL:-}  # a checkpoint folder inside the container; empty = bundled
  depends_on:
    redis:
      condition: service_healthy
  restart: unless-stopped

services:
  redis:
    image: redis:7-alpine
    # AOF, so queued jobs and results survive a Redis restart; memory bounded like a cache.
    command: ["redis-server", "--appendonly", "yes", "--appendfsync", "always", "--maxmemory", "2gb", "--maxmemory-policy", "noeviction"]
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
      - "8000:8000"
    environment:
      WAVEDIFF_REDIS_URL: redis://redis:6379/0
      WAVEDIFF_API_KEY: ${WAVEDIFF_API_KEY:-}
      WAVEDIFF_MAX_QUEUE: ${WAVEDIFF_MAX_QUEUE:-256}
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request as u; u.urlopen('http://127.0.0.1:8000/healthz', timeout=2)"]
      interval: 10s
      timeout: 3s
      retries: 5
      start_period: 20s

  worker:
    <<: *app
    command: ["wavediff", "worker", "--redis-url", "redis://redis:6379/0", "--threads", "${WAVEDIFF_THREADS:-2}",
              "--heartbeat-file", "/tmp/wavediff-worker.alive"]
    # SIGTERM drains: the running batch may finish before the container is killed.
    stop_grace_period: 90s
    healthcheck:
      test: ["CMD", "python", "-c", "import os, sys, time; sys.exit(time.time() - os.path.getmtime('/tmp/wavediff-worker.alive') > 30)"]
      interval: 10s
      timeout: 3s
      retries: 3
      start_period: 120s
    deploy:
      replicas: 1

volumes:
  redis-data:
