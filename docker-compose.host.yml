# One host on host networking: no bridge network, no container address; every service listens on
# 127.0.0.1 only (Redis on PLANA3R_REDIS_PORT, the API on PLANA3R_PORT), the images are built on the host's
# network too. Put a reverse proxy on the host in front of the API to serve it beyond this machine.
#   docker-compose -f docker-compose.yml -f docker-compose.host.yml up -d          (docs/deployment.md)
# The Redis AOF volume (redis-data), the result store (results) and the API keys (PLANA3R_API_KEYS, from the
# environment, required) are the base file's. One API and one Redis per host (each holds its port); workers
# scale (`--scale worker=N`: they listen on nothing).
services:
  redis:
    network_mode: host
    environment:
      REDIS_PORT: ${PLANA3R_REDIS_PORT:-6379}
      REDIS_CONF: bind 127.0.0.1

  # the base's `api` publishes a port, which host networking refuses (Compose 1.29 cannot drop a list in an
  # override): it moves to the `published-port` profile (not started), and `api-host` is the same service
  # (tests/service/test_deployment_files.py holds them equal) bound to 127.0.0.1
  api:
    profiles: ["published-port"]
    network_mode: host  # or Compose would still create the project's default (bridge) network for it

  api-host:
    build:
      context: .
      dockerfile: docker/Dockerfile.api
      network: host
      args:
        PYTHON_IMAGE: ${PLANA3R_PYTHON_IMAGE:-python:3.11-slim}
    image: plana3r-api:latest
    network_mode: host
    environment:
      PLANA3R_API_KEYS: ${PLANA3R_API_KEYS:?set PLANA3R_API_KEYS (comma-separated, 16+ characters each)}
      PLANA3R_REDIS_URL: redis://:${PLANA3R_REDIS_PASSWORD:?}@127.0.0.1:${PLANA3R_REDIS_PORT:-6379}/0
      PLANA3R_DATA_DIR: /data
      PLANA3R_BIND_HOST: 127.0.0.1
      PLANA3R_MODELS: ${PLANA3R_MODEL:-tiny}
      PLANA3R_MAX_QUEUE_LENGTH: ${PLANA3R_MAX_QUEUE_LENGTH:-100}
      PLANA3R_RATE_LIMIT_PER_MINUTE: ${PLANA3R_RATE_LIMIT_PER_MINUTE:-60}
      PLANA3R_RESULT_TTL_S: ${PLANA3R_RESULT_TTL_S:-86400}
      UVICORN_HOST: 127.0.0.1
      UVICORN_PORT: ${PLANA3R_PORT:-8000}
    volumes:
      - results:/data
    depends_on:
      redis:
        condition: service_healthy
    restart: unless-stopped

  worker:
    build:
      network: host
    network_mode: host
    environment:
      PLANA3R_REDIS_URL: redis://:${PLANA3R_REDIS_PASSWORD:?}@127.0.0.1:${PLANA3R_REDIS_PORT:-6379}/0
