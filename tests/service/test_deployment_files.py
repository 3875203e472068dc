"""The deployment files say what docs/deployment.md promises (no Docker engine is needed to check this)."""

from __future__ import annotations

import yaml
from svc_helpers import REPO


def _compose() -> dict:
    return yaml.safe_load((REPO / "docker-compose.yml").read_text())


def test_compose_redis_api_worker():
    c = _compose()
    redis, api, worker = (c["services"][k] for k in ("redis", "api", "worker"))
    cmd = " ".join(redis["command"])
    assert "--appendonly yes" in cmd and "noeviction" in cmd
    # a password, given on stdin (not argv); the health check authenticates
    assert "redis-server -" in cmd and "requirepass $$REDIS_PASSWORD" in cmd
    assert redis["environment"]["REDIS_PASSWORD"].startswith("${PLANA3R_REDIS_PASSWORD:?")
    assert "REDISCLI_AUTH" in redis["healthcheck"]["test"][-1] and "ping" in redis["healthcheck"]["test"][-1]
    assert any(v.endswith(":/data") for v in redis["volumes"]) and "ports" not in redis
    for svc in (api, worker):
        assert svc["depends_on"]["redis"]["condition"] == "service_healthy"
        assert "results:/data" in svc["volumes"]  # one shared result store
        assert svc["environment"]["PLANA3R_REDIS_URL"] == "redis://:${PLANA3R_REDIS_PASSWORD:?}@redis:6379/0"
    assert api["environment"]["PLANA3R_API_KEYS"].startswith("${PLANA3R_API_KEYS:?")
    dev = worker["deploy"]["resources"]["reservations"]["devices"][0]
    assert dev["driver"] == "nvidia" and dev["capabilities"] == ["gpu"] and dev["count"] == 1
    # `--scale worker=N` needs no fixed name and no host port on the worker
    assert "container_name" not in worker and "ports" not in worker
    assert set(c["volumes"]) == {"redis-data", "results"}


def test_dockerfiles():
    api = (REPO / "docker" / "Dockerfile.api").read_text()
    assert "python:3.11-slim" in api and "torch" not in api.split("RUN pip install", 1)[1].split("COPY")[0]
    assert "service.app:create_app" in api
    wk = (REPO / "docker" / "Dockerfile.worker").read_text()
    assert wk.count("FROM nvidia/cuda:") == 2 and "AS builder" in wk and "-runtime-" in wk
    assert "TORCH_CUDA_ARCH_LIST" in wk and "9.0" in wk and "8.0" in wk and "plana3r build-ext" in wk
    assert "torch==2.13.0" in wk
    for image in (api, wk):  # both images install the shared job package
        assert "COPY jobs ./jobs" in image and "COPY service ./service" in image


def test_api_image_pins_match_pyproject():
    """The API image installs its dependencies by hand (no torch): same pins as pyproject.toml, and the C
    HTTP parser / event loop uvicorn uses when present."""
    import tomllib

    deps = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["dependencies"]
    pins = dict(d.split("==", 1) for d in deps)
    api = (REPO / "docker" / "Dockerfile.api").read_text()
    block = api.split("RUN pip install", 1)[1].split("COPY")[0]
    listed = dict(tok.split("==", 1) for tok in block.replace("\\", " ").split() if "==" in tok)
    assert {"fastapi", "uvicorn", "httptools", "uvloop", "redis", "rq"} <= set(listed)
    assert {name: pins.get(name) for name in listed} == listed


def test_worker_runtime_loads_the_prebuilt_extension_without_nvcc():
    wk = (REPO / "docker" / "Dockerfile.worker").read_text()
    builder, runtime = wk.split("AS builder", 1)[1].split("AS worker", 1)
    for stage in (builder, runtime):  # the same build environment in both, or ninja would rebuild
        assert "TORCH_EXTENSION_SKIP_NVCC_GEN_DEPENDENCIES=1" in stage
        assert "PLANA3R_EXT_CACHE=/opt/plana3r-ext" in stage and "CUDA_HOME=/usr/local/cuda" in stage
    # the runtime stage proves at build time, as the runtime user, that the library loads there
    assert runtime.index("USER plana3r") < runtime.index("RUN plana3r build-ext")


def test_dockerignore_keeps_only_what_the_images_copy():
    lines = [
        ln.strip()
        for ln in (REPO / ".dockerignore").read_text().splitlines()
        if ln.strip() and not ln.startswith("#")
    ]
    assert lines[0] == "*"  # everything else (.venv, data, runs) stays out of the build context
    allowed = {ln[1:] for ln in lines if ln.startswith("!")}
    for name in ("Dockerfile.api", "Dockerfile.worker"):
        for ln in (REPO / "docker" / name).read_text().splitlines():
            if ln.startswith("COPY ") and "--from=" not in ln:
                for src in ln.split()[1:-1]:
                    assert src in allowed, (name, src)
