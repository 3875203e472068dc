# Plana3R on one host:   PLANA3R_API_KEYS=... PLANA3R_REDIS_PASSWORD=... docker compose up -d --build --scale worker=2
# Overrides (docs/deployment.md): docker-compose.host.yml (host networking, every service on 127.0.0.1 only),
# docker-compose.cpu.yml (the CPU worker image in place of the GPU one). Works with Compose v2 (`docker compose`)
# and Debian 12's docker-compose 1.29 (hence no top-level `name:`: the project name is `-p NAME`, else the
# folder's name).
# Redis is the trust boundary: whoever can write to it can make a worker run any importable function (RQ
# job records name a function), so it has a password and no published port (docs/deployment.md).
# (every replica reserves the first GPU; to pin one worker per GPU on a multi-GPU host, see docs/deployment.md)
services:
  redis:
    # PLANA3R_REDIS_IMAGE=plana3r-local/redis:7 where Docker Hub cannot be reached (docker/local-bases.sh)
    image: ${PLANA3R_REDIS_IMAGE:-redis:7.2}
    user: redis  # both images have the user, owning /data; not root
    environment:
      REDIS_PASSWORD: ${PLANA3R_REDIS_PASSWORD:?set PLANA3R_REDIS_PASSWORD (a long random string)}
      REDIS_PORT: "6379"
      REDIS_CONF: ""  # extra redis.conf lines (the host override: `bind 127.0.0.1`)
    # the password goes in through stdin (`redis-server -`), not argv, which `ps` shows on the host
    command:
      - sh
      - -c
      - |
        exec redis-server - --port "$$REDIS_PORT" --appendonly yes --appendfsync everysec --save "" --maxmemory-policy noeviction <<EOF
        requirepass $$REDIS_PASSWORD
        $$REDIS_CONF
        EOF
    volumes:
      - redis-data:/data
    healthcheck:
      test: ["CMD-SHELL", "REDISCLI_AUTH=\"$$REDIS_PASSWORD\" redis-cli -p \"$$REDIS_PORT\" ping | grep -q PONG"]
      interval: 5s
      timeout: 3s
      retries: 10
    restart: unless-stopped

  api:
    build:
      context: .
      dockerfile: docker/Dockerfile.api
      args:  # the base image; PLANA3R_PYTHON_IMAGE=plana3r-local/python:3.11 without Docker Hub
        PYTHON_IMAGE: ${PLANA3R_PYTHON_IMAGE:-python:3.11-slim}
    image: plana3r-api:latest
    environment:
      PLANA3R_API_KEYS: ${PLANA3R_API_KEYS:?set PLANA3R_API_KEYS (comma-separated, 16+ characters each)}
      PLANA3R_REDIS_URL: redis://:${PLANA3R_REDIS_PASSWORD:?}@redis:6379/0
      PLANA3R_DATA_DIR: /data
      PLANA3R_BIND_HOST: 0.0.0.0
      PLANA3R_MODELS: ${PLANA3R_MODEL:-tiny}
      PLANA3R_MAX_QUEUE_LENGTH: ${PLANA3R_MAX_QUEUE_LENGTH:-100}
      PLANA3R_RATE_LIMIT_PER_MINUTE: ${PLANA3R_RATE_LIMIT_PER_MINUTE:-60}
      PLANA3R_RESULT_TTL_S: ${PLANA3R_RESULT_TTL_S:-86400}
    ports:
      - "${PLANA3R_PORT:-8000}:8000"
    volumes:
      - results:/data
    depends_on:
      redis:
        condition: service_healthy
    restart: unless-stopped

  worker:
    build:
      context: .
      dockerfile: docker/Dockerfile.worker
    image: plana3r-worker:latest
    environment:
      PLANA3R_REDIS_URL: redis://:${PLANA3R_REDIS_PASSWORD:?}@redis:6379/0
      PLANA3R_DATA_DIR: /data
      PLANA3R_MODEL: ${PLANA3R_MODEL:-tiny}
      PLANA3R_CHECKPOINT: ${PLANA3R_CHECKPOINT:-}
      PLANA3R_DEVICE: cuda
      PLANA3R_JOB_TIMEOUT_S: ${PLANA3R_JOB_TIMEOUT_S:-600}
      PLANA3R_MAX_OUTPUT_SIDE: ${PLANA3R_MAX_OUTPUT_SIDE:-2048}
    volumes:
      - results:/data
      - ${PLANA3R_CHECKPOINT_DIR:-./checkpoints}:/checkpoints:ro
    depends_on:
      redis:
        condition: service_healthy
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: 1
              capabilities: [gpu]
    # a GPU worker's memory is bounded by the output resolution and this limit (PLANA3R_JOB_MEMORY_MB applies
    # to CPU workers only); over it the kernel kills the worker, compose restarts it and another worker's
    # reaper re-queues or fails the job (worker-lost)
    mem_limit: ${PLANA3R_WORKER_MEM_LIMIT:-16g}
    restart: unless-stopped
    # an init process as PID 1 passes SIGTERM on: a PID 1 ignores a signal it has no handler for yet, so a
    # stop during the worker's start-up would otherwise wait out the whole grace period
    init: true
    stop_grace_period: 10m  # SIGTERM = warm shutdown: the running job finishes first

volumes:
  redis-data:
  results:
