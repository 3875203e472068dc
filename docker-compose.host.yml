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

  api:
    build:
      network: host
    network_mode: host
    environment:
      PLANA3R_REDIS_URL: redis://:${PLANA3R_REDIS_PASSWORD:?}@127.0.0.1:${PLANA3R_REDIS_PORT:-6379}/0
      PLANA3R_BIND_HOST: 127.0.0.1
      UVICORN_HOST: 127.0.0.1
      UVICORN_PORT: ${PLANA3R_PORT:-8000}

  worker:
    build:
      network: host
    network_mode: host
    environment:
      PLANA3R_REDIS_URL: redis://:${PLANA3R_REDIS_PASSWORD:?}@127.0.0.1:${PLANA3R_REDIS_PORT:-6379}/0
