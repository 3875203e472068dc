# Fresh machine: `make test` (installs everything into .venv, then runs the whole suite).
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install system-deps test lint serve build-ext bench clean docker-deps docker-lint docker-test

$(STAMP): pyproject.toml setup.py $(wildcard tools/package-lock.json)
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q torch==2.13.0   # CPU build from local disk; pinned so pip never resolves a CUDA torch
	$(BIN)/pip install -q -e ".[dev]"
	if [ -f tools/package-lock.json ]; then npm ci --silent --prefix tools; fi   # gltf-validator (tests)
	touch $(STAMP)

# The native extension is built here (cached per user, keyed by its sources; a no-op load when built), so
# neither the first job of `make serve` nor the first `plana3r reconstruct` pays for the compile.
install: system-deps $(STAMP)
	$(BIN)/plana3r build-ext

system-deps:
	bash scripts/install-system-deps.sh

lint: install
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

test: install
	$(BIN)/ruff check .
	$(BIN)/python -m pytest

# Options pass through ARGS, e.g. make serve ARGS="--port 8080 --host 0.0.0.0 --workers 2"
serve: install
	$(BIN)/plana3r serve $(ARGS)

build-ext: install

# Docker (docs/deployment.md). docker-deps: Debian's engine, compose and debootstrap, with apt where missing.
DOCKER_TOOLS_OK := command -v dockerd && command -v debootstrap && command -v docker-compose
docker-deps:
	@($(DOCKER_TOOLS_OK)) > /dev/null || (apt-get update -qq && \
	  DEBIAN_FRONTEND=noninteractive apt-get install -y -q docker.io docker-compose debootstrap)

# hadolint on every Dockerfile, and compose's own check of the compose files as deployed (base; one host;
# one host with the CPU worker). Needs no engine.
COMPOSE_CHECK_ENV := PLANA3R_API_KEYS=0123456789abcdef PLANA3R_REDIS_PASSWORD=check
docker-lint: install docker-deps
	$(BIN)/hadolint docker/Dockerfile.api docker/Dockerfile.worker docker/local/Dockerfile.*
	$(COMPOSE_CHECK_ENV) docker-compose -f docker-compose.yml config -q
	$(COMPOSE_CHECK_ENV) docker-compose -f docker-compose.yml -f docker-compose.host.yml config -q
	$(COMPOSE_CHECK_ENV) docker-compose -f docker-compose.yml -f docker-compose.host.yml \
	  -f docker-compose.cpu.yml config -q

# The stack built and run for real, end to end (docker/stack_test.py says every step); root, one command.
docker-test: docker-lint
	$(BIN)/python docker/stack_test.py

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .ruff_cache
