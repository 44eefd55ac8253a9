# Production-style deployment: Redis (AOF, no eviction), the API, and workers that scale out with
# `docker-compose up --scale worker=N` (or run `interplay worker` on any machine that reaches Redis).
#
# It refuses to start without two secrets, in the environment or an .env file beside it:
#   INTERPLAY_API_KEYS         comma-separated API keys (the API is published on port 8000)
#   INTERPLAY_REDIS_PASSWORD   Redis's password; URL-safe characters only, as it goes into a URL
#                              (e.g. `openssl rand -hex 32`)
version: "3.8"

x-interplay-env: &interplay-env
  INTERPLAY_REDIS_URL: redis://:${INTERPLAY_REDIS_PASSWORD:?set INTERPLAY_REDIS_PASSWORD}@redis:6379/0
  INTERPLAY_API_KEYS: ${INTERPLAY_API_KEYS:?set INTERPLAY_API_KEYS (comma-separated keys)}
  INTERPLAY_MAX_JOB_SECONDS: ${INTERPLAY_MAX_JOB_SECONDS:-3600}
  INTERPLAY_LOG_FORMAT: json

services:
  redis:
    image: redis:7-alpine
    command:
      - redis-server
      - --appendonly
      - "yes"
      - --appendfsync
      - everysec
      - --requirepass
      - ${INTERPLAY_REDIS_PASSWORD:?set INTERPLAY_REDIS_PASSWORD}
      # A cap, so a flood of jobs fills Redis (writes refused: the API answers 503) instead of the host.
      - --maxmemory
      - ${INTERPLAY_REDIS_MAXMEMORY:-2gb}
      - --maxmemory-policy
      - noeviction
      # The official image builds Redis with protected mode off; back on, should the password go.
      - --protected-mode
      - "yes"
    environment:
      # redis-cli reads its password here: the healthcheck's command line does not carry it.
      REDISCLI_AUTH: ${INTERPLAY_REDIS_PASSWORD:?set INTERPLAY_REDIS_PASSWORD}
    volumes:
      - redis-data:/data
    healthcheck:
      # PONG only when authenticated: a NOAUTH or WRONGPASS answer is unhealthy, whatever the exit code.
      test: ["CMD-SHELL", "redis-cli ping | grep -q PONG"]
      interval: 5s
      timeout: 3s
      retries: 10
    restart: unless-stopped

  api:
    build: .
    command: ["uvicorn", "service.app:app", "--host", "0.0.0.0", "--port", "8000", "--workers", "2"]
    environment:
      <<: *interplay-env
      # What the command binds: the API checks at start that a non-loopback host has keys.
      INTERPLAY_HOST: 0.0.0.0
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
