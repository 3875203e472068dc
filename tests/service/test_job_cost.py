"""A job's cost is bounded by its upload (issue 14.1): the per-job pixel budget is refused in the API, the
per-view maps are bounded in resolution, and a job over its memory limit fails while the worker lives on.

The real backend (tiny model, compiled extension) runs in a real worker process; its peak RSS (VmHWM) is
read from /proc after the job and printed for docs/reliability.md."""

from __future__ import annotations

import io
import json
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import AUTH_A, KEY_A, KEY_B, make_settings
from fastapi.testclient import TestClient
from PIL import Image
from svc_helpers import service_env, start_worker, stop_procs, wait_status, wait_workers

from service.app import create_app


def _png(w: int, h: int, seed: int = 0) -> bytes:
    """A textured w x h PNG (16 px blocks), small on the wire."""
    rng = np.random.default_rng(seed)
    blocks = (rng.random((h // 64 + 1, w // 64 + 1, 3)) * 255).astype(np.uint8)
    img = np.kron(blocks, np.ones((64, 64, 1), np.uint8))[:h, :w]
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(img)).save(buf, format="PNG", compress_level=1)
    return buf.getvalue()


def _post(client, blobs, w, h):
    files = [("images", (f"{k}.png", b, "image/png")) for k, b in enumerate(blobs)]
    K = {"fx": 0.8 * w, "fy": 0.8 * w, "cx": w / 2 - 0.5, "cy": h / 2 - 0.5}
    return client.post("/v1/jobs", files=files, data={"intrinsics": json.dumps(K)}, headers=AUTH_A)


def test_job_over_the_pixel_budget_is_413_with_the_numbers(redis_srv, data_dir, rconn):
    """16 x 6000x6000 (each under the 40 MP image cap, 576 MP together) is refused before queueing."""
    rconn.flushdb()
    blob = _png(6000, 6000)
    with TestClient(create_app(make_settings(redis_srv, data_dir))) as c:
        r = _post(c, [blob] * 16, 6000, 6000)
        assert r.status_code == 413, r.text
        body = r.json()
        assert (
            body["type"].endswith("/job-too-large")
            and r.headers["content-type"] == "application/problem+json"
        )
        assert body["pixels"] == 16 * 36_000_000 and body["limit"] == 200_000_000
        assert "576000000 pixels" in body["detail"] and "200000000" in body["detail"]
        assert rconn.llen("rq:queue:plana3r-tiny") == 0


def _vm_hwm_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    raise AssertionError("no VmHWM")


@pytest.fixture()
def real_worker(redis_srv, data_dir, rconn, tmp_path):
    started = []

    def start(**env_extra: str):
        rconn.flushdb()
        env = service_env(redis_srv.url, data_dir, PLANA3R_API_KEYS=f"{KEY_A},{KEY_B}", **env_extra)
        env.pop("PLANA3R_PIPELINE")  # the default: the real backend
        proc = start_worker(env, tmp_path / "worker.log")
        started.append(proc)
        wait_workers(rconn, 1, timeout=600)  # the first start may compile the extension
        return proc

    yield start
    stop_procs(started)


@pytest.mark.slow
def test_largest_accepted_job_runs_with_bounded_maps_and_memory(redis_srv, data_dir, real_worker, capsys):
    """16 images of 3535x3535 (12.5 MP each, just under 200 MP together: the largest job the API accepts)
    finish, with maps at the output bound and a bounded peak RSS. The bound is set to 256 px here (the
    network's own size: the check is the same, matching, refinement, render and segmentation a quarter of
    512's pixels) to keep the CPU time of a 16-view job small on a 2-core test machine; docs/reliability.md
    has the figures at 2048."""
    bound = 256
    proc = real_worker(PLANA3R_MAX_OUTPUT_SIDE=str(bound))
    idle_mb = _vm_hwm_mb(proc.pid)
    side = 3535
    blob = _png(side, side)
    with TestClient(create_app(make_settings(redis_srv, data_dir))) as c:
        t0 = time.time()
        r = _post(c, [blob] * 16, side, side)
        assert r.status_code == 202, r.text
        body = wait_status(c, r.json()["id"], ("succeeded", "failed"), AUTH_A, timeout=900)
        elapsed = time.time() - t0
        assert body["status"] == "succeeded", body
        result = c.get(f"/v1/jobs/{body['id']}/result", headers=AUTH_A).json()
    assert {(v["width"], v["height"]) for v in result["views"]} == {(bound, bound)}
    K = result["views"][0]["K"]
    assert K[0][0] == pytest.approx(0.8 * side * bound / side)  # K scaled with the maps
    peak_mb = _vm_hwm_mb(proc.pid)
    with capsys.disabled():
        print(
            f"\n16 x {side}x{side} (maps {bound}px): {elapsed:.0f} s, worker VmHWM {peak_mb:.0f} MB "
            f"(idle {idle_mb:.0f} MB)"
        )
    assert peak_mb < 3000, peak_mb


@pytest.mark.slow
def test_job_over_its_memory_limit_fails_and_the_worker_lives_on(redis_srv, data_dir, real_worker):
    proc = real_worker(PLANA3R_JOB_MEMORY_MB="400", PLANA3R_MAX_OUTPUT_SIDE="2048")
    side = 3000
    blob = _png(side, side)
    with TestClient(create_app(make_settings(redis_srv, data_dir))) as c:
        r = _post(c, [blob] * 4, side, side)
        assert r.status_code == 202, r.text
        body = wait_status(c, r.json()["id"], ("succeeded", "failed"), AUTH_A, timeout=600)
        assert body["status"] == "failed", body
        err = body["error"]
        assert err["type"].endswith("/job-memory") and "400 MiB" in err["detail"], err
        assert proc.poll() is None  # the worker survived
        small = _post(c, [_png(128, 96, 1), _png(128, 96, 2)], 128, 96)
        body = wait_status(c, small.json()["id"], ("succeeded", "failed"), AUTH_A, timeout=300)
        assert body["status"] == "succeeded", body.get("error")
