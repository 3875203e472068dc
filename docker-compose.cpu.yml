# A host without a GPU: the CPU worker image (docker/Dockerfile.worker, target worker-cpu) in place of the
# GPU worker, which moves to the `gpu` profile (not started). With the host override:
#   docker-compose -f docker-compose.yml -f docker-compose.host.yml -f docker-compose.cpu.yml up -d
# `worker-cpu` has the GPU worker's settings (tests/service/test_deployment_files.py holds them equal) but
# no GPU reservation, PLANA3R_DEVICE=cpu and the CPU job memory cap (PLANA3R_JOB_MEMORY_MB).
services:
  worker:
    profiles: ["gpu"]

  worker-cpu:
    build:
      context: .
      dockerfile: docker/Dockerfile.worker
      target: worker-cpu
      network: host
      args:
        PYTHON_IMAGE: ${PLANA3R_PYTHON_IMAGE:-python:3.11-slim}
        # torch's CPU wheel comes from docker/wheels/ when one is there; empty = no extra index
        TORCH_INDEX: ${PLANA3R_TORCH_INDEX-https://download.pytorch.org/whl/cpu}
    image: plana3r-worker-cpu:latest
    network_mode: host
    environment:
      PLANA3R_REDIS_URL: redis://:${PLANA3R_REDIS_PASSWORD:?}@127.0.0.1:${PLANA3R_REDIS_PORT:-6379}/0
      PLANA3R_DATA_DIR: /data
      PLANA3R_MODEL: ${PLANA3R_MODEL:-tiny}
      PLANA3R_CHECKPOINT: ${PLANA3R_CHECKPOINT:-}
      PLANA3R_DEVICE: cpu
      PLANA3R_JOB_TIMEOUT_S: ${PLANA3R_JOB_TIMEOUT_S:-600}
      PLANA3R_MAX_OUTPUT_SIDE: ${PLANA3R_MAX_OUTPUT_SIDE:-2048}
      PLANA3R_JOB_MEMORY_MB: ${PLANA3R_JOB_MEMORY_MB:-6144}
    volumes:
      - results:/data
      - ${PLANA3R_CHECKPOINT_DIR:-./checkpoints}:/checkpoints:ro
    depends_on:
      redis:
        condition: service_healthy
    mem_limit: ${PLANA3R_WORKER_MEM_LIMIT:-16g}
    restart: unless-stopped
    # an init process as PID 1 passes SIGTERM on: a PID 1 ignores a signal it has no handler for yet, so a
    # stop during the worker's start-up would otherwise wait out the whole grace period
    init: true
    stop_grace_period: 10m  # SIGTERM = warm shutdown: the running job finishes first
