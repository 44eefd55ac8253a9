# Production-style deployment: a TLS proxy (nginx, the only published service: 443, and 80 which
# redirects), the API behind it, Redis (AOF, no eviction), and a worker service per workload
# (solve, train) and predictors, each scaling out with `docker-compose up --scale worker-solve=N`.
#
# It refuses to start without two secrets, in the environment or an .env file beside it:
#   INTERPLAY_API_KEYS            comma-separated owner:key pairs (or bare keys)
#   INTERPLAY_REDIS_PASSWORD_FILE a file holding Redis's password, one line of URL-safe characters
#                                 (e.g. `openssl rand -hex 32 > deploy/secrets/redis_password`);
#                                 it reaches Redis and the app as a secret file, in no variable
# and a certificate: cert.pem and key.pem in INTERPLAY_TLS_DIR (default ./deploy/tls; its README
# makes a self-signed one for a trial).
version: "3.8"

x-interplay-env: &interplay-env
  # The app's Redis user (deploy/redis/interplay.acl); its password comes from the secret file.
  INTERPLAY_REDIS_URL: redis://interplay@redis:6379/0
  INTERPLAY_REDIS_PASSWORD_FILE: /run/secrets/redis_password
  INTERPLAY_API_KEYS: ${INTERPLAY_API_KEYS:?set INTERPLAY_API_KEYS (comma-separated keys)}
  INTERPLAY_MAX_JOB_SECONDS: ${INTERPLAY_MAX_JOB_SECONDS:-3600}
  INTERPLAY_LOG_FORMAT: json

# What every worker and predictor shares; each service names its command.
x-worker: &worker
  build: .
  secrets:
    - redis_password
  environment:
    <<: *interplay-env
    INTERPLAY_WORKER_CONCURRENCY: ${INTERPLAY_WORKER_CONCURRENCY:-2}
  depends_on:
    redis:
      condition: service_healthy
  # Long solves: give a running job time to finish on `docker-compose stop`.
  stop_grace_period: 2m
  restart: unless-stopped

services:
  redis:
    # A patched release, pinned: a rebuild gets the same server.
    image: redis:7.4.2-alpine
    secrets:
      - redis_password
    # The password goes from the secret file into a users file only Redis reads (printf is the
    # shell's own: it is on no command line; a final newline or CR in the file is dropped); the
    # default user is off, and the app's user may run what the app runs, no admin or dangerous
    # command (deploy/redis/interplay.acl).
    command:
      - sh
      - -c
      - >-
        umask 077 &&
        password=$$(tr -d '\r\n' < /run/secrets/redis_password) &&
        printf 'user default off\nuser interplay %s >%s\n' "$$(cat /etc/interplay/interplay.acl)" "$$password"
        > /tmp/users.acl && chown redis /tmp/users.acl &&
        exec docker-entrypoint.sh redis-server
        --aclfile /tmp/users.acl
        --appendonly yes
        --appendfsync everysec
        --maxmemory ${INTERPLAY_REDIS_MAXMEMORY:-2gb}
        --maxmemory-policy noeviction
        --protected-mode yes
    # (a cap, so a flood of jobs fills Redis (writes refused: the API answers 503) instead of the
    # host; the official image builds Redis with protected mode off: back on, should the users go)
    volumes:
      - redis-data:/data
      - ./deploy/redis/interplay.acl:/etc/interplay/interplay.acl:ro
    healthcheck:
      # PONG only when authenticated: a NOAUTH or WRONGPASS answer is unhealthy, whatever the exit code.
      test: ["CMD-SHELL", "REDISCLI_AUTH=$$(tr -d '\\r\\n' < /run/secrets/redis_password) redis-cli --user interplay ping | grep -q PONG"]
      interval: 5s
      timeout: 3s
      retries: 10
    restart: unless-stopped

  proxy:
    image: nginx:1.27.3-alpine
    # The image renders templates/*.template into conf.d/ with these variables at start.
    environment:
      API_UPSTREAM: api:8000
      DNS_RESOLVER: 127.0.0.11
    volumes:
      - ./deploy/nginx/interplay.conf.template:/etc/nginx/templates/default.conf.template:ro
      - ${INTERPLAY_TLS_DIR:-./deploy/tls}:/etc/nginx/tls:ro
    ports:
      - "443:443"
      - "80:80"
    depends_on:
      api:
        condition: service_healthy
    restart: unless-stopped

  api:
    build: .
    # Behind the proxy only (nothing published): keep-alive below the proxy's, and a cap on
    # connections so a flood is refused (503) before it exhausts the process.
    command:
      - uvicorn
      - service.app:app
      - --host
      - 0.0.0.0
      - --port
      - "8000"
      - --workers
      - "2"
      - --timeout-keep-alive
      - "20"
      - --limit-concurrency
      - "1000"
      - --backlog
      - "2048"
      - --no-server-header
      - --proxy-headers
      - --forwarded-allow-ips
      - "*"
    secrets:
      - redis_password
    environment:
      <<: *interplay-env
      # What the command binds: the API checks at start that a non-loopback host has keys.
      INTERPLAY_HOST: 0.0.0.0
    expose:
      - "8000"
    depends_on:
      redis:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/v1/health')"]
      interval: 10s
      timeout: 3s
      retries: 5
    restart: unless-stopped

  # One service per workload, each scaled on its own (`--scale worker-solve=4`), or run
  # `interplay worker --queues solve|train` / `interplay predictor` on any machine that reaches Redis.
  worker-solve:
    <<: *worker
    # Games, forests, coverage and evaluations (minutes at most): never held by a training.
    command: ["interplay", "worker", "--queues", "solve", "--no-predictor"]

  worker-train:
    <<: *worker
    # trajectory.train and policy.train (up to an hour each).
    command: ["interplay", "worker", "--queues", "train", "--no-predictor"]
    environment:
      <<: *interplay-env
      INTERPLAY_WORKER_CONCURRENCY: ${INTERPLAY_TRAIN_CONCURRENCY:-1}

  predictor:
    <<: *worker
    # POST /v1/predictions, answered in milliseconds from the trained models.
    command: ["interplay", "predictor"]
    stop_grace_period: 10s

  # `docker-compose --profile gpu up`: training and predictions on an NVIDIA GPU, from an image with
  # CUDA's torch (INTERPLAY_TORCH_DEVICE auto: the GPU where torch sees one, else the CPU).
  worker-train-gpu:
    <<: *worker
    build:
      context: .
      args:
        TORCH_INDEX: https://download.pytorch.org/whl/cu126
    profiles: ["gpu"]
    command: ["interplay", "worker", "--queues", "train", "--no-predictor"]
    environment:
      <<: *interplay-env
      INTERPLAY_WORKER_CONCURRENCY: ${INTERPLAY_TRAIN_CONCURRENCY:-1}
      INTERPLAY_TORCH_DEVICE: auto
    deploy: &gpu
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: 1
              capabilities: [gpu]

  predictor-gpu:
    <<: *worker
    build:
      context: .
      args:
        TORCH_INDEX: https://download.pytorch.org/whl/cu126
    profiles: ["gpu"]
    command: ["interplay", "predictor"]
    environment:
      <<: *interplay-env
      INTERPLAY_TORCH_DEVICE: auto
    stop_grace_period: 10s
    deploy: *gpu

volumes:
  redis-data:

secrets:
  redis_password:
    file: ${INTERPLAY_REDIS_PASSWORD_FILE:?set INTERPLAY_REDIS_PASSWORD_FILE (a file holding Redis's password)}
