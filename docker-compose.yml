# Production-style deployment: Redis (AOF, no eviction), the API, and workers that scale out with
# `docker-compose up --scale worker=N` (or run `interplay worker` on any machine that reaches Redis).
version: "3.8"

services:
  redis:
    image: redis:7-alpine
    command:
      - redis-server
      - --appendonly
      - "yes"
      - --appendfsync
      - everysec
      - --maxmemory-policy
      - noeviction
    volumes:
      - redis-data:/data
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      timeout: 3s
      retries: 10
    restart: unless-stopped

  api:
    build: .
    command: ["uvicorn", "service.app:app", "--host", "0.0.0.0", "--port", "8000", "--workers", "2"]
    environment: &interplay-env
      INTERPLAY_REDIS_URL: redis://redis:6379/0
      INTERPLAY_API_KEYS: ${INTERPLAY_API_KEYS:-}
      INTERPLAY_MAX_JOB_SECONDS: ${INTERPLAY_MAX_JOB_SECONDS:-3600}
      INTERPLAY_LOG_FORMAT: json
    ports:
      - "8000:8000"
    depends_on:
      redis:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/v1/health')"]
      interval: 10s
      timeout: 3s
      retries: 5
    restart: unless-stopped

  worker:
    build: .
    command: ["interplay", "worker"]
    environment:
      <<: *interplay-env
      INTERPLAY_WORKER_CONCURRENCY: ${INTERPLAY_WORKER_CONCURRENCY:-2}
    depends_on:
      redis:
        condition: service_healthy
    # Long solves: give a running job time to finish on `docker-compose stop`.
    stop_grace_period: 2m
    restart: unless-stopped

volumes:
  redis-data:
