"""Real worker processes (`plana3r worker`, simulated backend) against a real Redis: the job lifecycle,
cancel, failures, a worker SIGKILLed mid-job, Redis restarted with AOF, and 50 concurrent submissions."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import pytest
from conftest import AUTH_A, KEY_A, KEY_B, make_settings
from fastapi.testclient import TestClient
from svc_helpers import (
    REPO,
    exif_photo,
    free_port,
    intr,
    png_bytes,
    service_env,
    start_api,
    start_worker,
    stop_procs,
    wait_http,
    wait_status,
    wait_workers,
)

from service.app import create_app


@pytest.fixture()
def env(redis_srv, data_dir, rconn):
    rconn.flushdb()
    return service_env(redis_srv.url, data_dir, PLANA3R_API_KEYS=f"{KEY_A},{KEY_B}")


@pytest.fixture()
def procs():
    started: list[subprocess.Popen] = []
    yield started
    stop_procs(started)


def _files(n: int = 2):
    return [("images", (f"v{k}.png", png_bytes(64, 48, (10 * k, 50, 90)), "image/png")) for k in range(n)]


def _submit(client, n: int = 2, **headers):
    r = client.post(
        "/v1/jobs", files=_files(n), data={"intrinsics": json.dumps(intr())}, headers={**AUTH_A, **headers}
    )
    assert r.status_code == 202, r.text
    return r.json()["id"]


def _log_tail(path: Path) -> str:
    return path.read_text(errors="replace")[-3000:] if path.exists() else ""


def test_job_runs_to_success_with_progress_and_artifacts(env, procs, rconn, tmp_path, redis_srv, data_dir):
    env["PLANA3R_SIM_STAGE_S"] = "0.2"
    log = tmp_path / "w.log"
    procs.append(start_worker(env, log))
    wait_workers(rconn, 1)
    with TestClient(create_app(make_settings(redis_srv, data_dir))) as c:
        ready = c.get("/readyz")
        assert ready.status_code == 200 and ready.json()["models"] == {"tiny": 1}, ready.text
        job_id = _submit(c)
        stages = set()
        deadline = time.time() + 30
        body = {}
        while time.time() < deadline:
            body = c.get(f"/v1/jobs/{job_id}", headers=AUTH_A).json()
            stages.add(body["progress"]["stage"])
            if body["status"] == "succeeded":
                break
            assert body["status"] in ("queued", "running"), (body, _log_tail(log))
            time.sleep(0.05)
        assert body["status"] == "succeeded", _log_tail(log)
        pipeline_stages = {"preprocess", "encode", "decode", "primitives", "merge", "segment", "export"}
        assert len(stages & pipeline_stages) >= 3, stages
        assert body["progress"]["fraction"] == 1.0 and body["attempts"] == 1
        assert body["started_at"] and body["finished_at"] and body["timings_ms"]["segment"] >= 100
        links = body["links"]
        assert len(links["views"]) == 2
        assert c.get(links["result"], headers=AUTH_A).json()["views"][1]["index"] == 1
        glb = c.get(links["scene_glb"], headers=AUTH_A)
        assert glb.headers["content-type"] == "model/gltf-binary" and glb.content[:4] == b"glTF"
        ply = c.get(links["primitives_ply"], headers=AUTH_A)
        assert ply.content.startswith(b"ply")
        assert f"{job_id}-primitives.ply" in ply.headers["content-disposition"]
        assert ply.headers["cache-control"] == "private, max-age=3600"
        # scene_textured.glb is not among the default outputs
        textured = c.get(f"/v1/jobs/{job_id}/scene_textured.glb", headers=AUTH_A)
        assert textured.status_code == 404 and textured.headers["content-type"] == "application/problem+json"
        assert textured.json()["detail"] == "this job produced no scene_textured.glb (not in options.outputs)"
        png = c.get(links["views"][0]["depth"], headers=AUTH_A)
        assert png.headers["content-type"] == "image/png" and png.content[:4] == b"\x89PNG"
        assert c.get(f"/v1/jobs/{job_id}/views/2/depth.png", headers=AUTH_A).status_code == 404
        m = c.get("/metrics").text
        assert 'plana3r_job_stage_seconds_count{stage="merge"} 1.0' in m
        assert 'plana3r_jobs_finished_total{status="succeeded"} 1.0' in m
        # nothing half-written is left behind
        assert sorted(p.name for p in (data_dir / "jobs" / job_id).iterdir()) == ["artifacts", "inputs"]


def test_cancel_running_job_between_stages(env, procs, rconn, tmp_path, redis_srv, data_dir):
    env["PLANA3R_SIM_STAGE_S"] = "0.4"
    procs.append(start_worker(env, tmp_path / "w.log"))
    wait_workers(rconn, 1)
    with TestClient(create_app(make_settings(redis_srv, data_dir))) as c:
        job_id = _submit(c)
        wait_status(c, job_id, ("running",), AUTH_A)
        r = c.delete(f"/v1/jobs/{job_id}", headers=AUTH_A)
        assert r.status_code == 202 and r.json()["cancel_requested"] is True
        body = wait_status(c, job_id, ("canceled", "succeeded", "failed"), AUTH_A, timeout=10)
        assert body["status"] == "canceled"
        assert not (data_dir / "jobs" / job_id / "artifacts").exists()
        # the worker goes on with the next job
        nxt = _submit(c)
        env_done = wait_status(c, nxt, ("succeeded", "failed"), AUTH_A, timeout=20)
        assert env_done["status"] == "succeeded"


def test_pipeline_error_fails_with_problem_and_no_traceback(env, procs, rconn, tmp_path, redis_srv, data_dir):
    env["PLANA3R_SIM_FAIL_STAGE"] = "merge"
    log = tmp_path / "w.log"
    procs.append(start_worker(env, log))
    wait_workers(rconn, 1)
    with TestClient(create_app(make_settings(redis_srv, data_dir))) as c:
        job_id = _submit(c)
        body = wait_status(c, job_id, ("failed", "succeeded"), AUTH_A, timeout=20)
        assert body["status"] == "failed"
        err = body["error"]
        assert err["type"].endswith("/job-failed") and err["stage"] == "merge"
        assert "RuntimeError" in err["detail"] and "Traceback" not in json.dumps(body)
        assert c.get(f"/v1/jobs/{job_id}/scene.glb", headers=AUTH_A).status_code == 409
        assert "Traceback" in _log_tail(log)  # the full log stays on the worker
        assert procs[0].poll() is None  # the worker survived


def test_worker_that_cannot_load_fails_loudly(env, tmp_path):
    env["PLANA3R_PIPELINE"] = "worker.backends:NoSuchBackend"
    p = subprocess.run(
        [sys.executable, "-m", "plana3r_cli", "worker"],
        env=env,
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert p.returncode == 3
    assert "cannot start" in p.stderr


def _kill_worker_running(c, rconn, procs, job_id):
    """SIGKILL the worker process that runs `job_id` (worker names are host.pid.random)."""
    worker = rconn.hget(f"plana3r:job:{job_id}", "worker")
    pid = int(worker.split(".")[-2])
    victim = next(p for p in procs if p.pid == pid)
    victim.send_signal(signal.SIGKILL)
    victim.wait(5)
    return victim


def test_sigkilled_worker_job_ends_failed_in_bounded_time(env, procs, rconn, tmp_path, redis_srv, data_dir):
    """The other (live) worker's reaper fails the job of the killed one; the API only reads."""
    env["PLANA3R_SIM_STAGE_S"] = "1.0"
    env["PLANA3R_ABANDONED_RETRIES"] = "0"
    procs.append(start_worker(env, tmp_path / "w1.log"))
    procs.append(start_worker(env, tmp_path / "w2.log"))
    wait_workers(rconn, 2)
    settings = make_settings(redis_srv, data_dir, abandoned_retries=0)
    with TestClient(create_app(settings)) as c:
        job_id = _submit(c)
        wait_status(c, job_id, ("running",), AUTH_A)
        _kill_worker_running(c, rconn, procs, job_id)
        t0 = time.time()
        body = wait_status(c, job_id, ("failed", "succeeded", "queued"), AUTH_A, timeout=30)
        elapsed = time.time() - t0
        assert body["status"] == "failed", body
        assert body["error"]["type"].endswith("/worker-lost")
        # worker_ttl (2 s) + reaper interval (0.5 s) + polling slack
        assert elapsed < settings.worker_ttl_s + settings.reaper_interval_s + 3, elapsed
        nxt = _submit(c)  # the next job runs on the surviving worker
        assert wait_status(c, nxt, ("succeeded", "failed"), AUTH_A, timeout=30)["status"] == "succeeded"


def test_sigkilled_worker_job_is_retried_once(env, procs, rconn, tmp_path, redis_srv, data_dir):
    env["PLANA3R_SIM_STAGE_S"] = "0.5"
    env["PLANA3R_ABANDONED_RETRIES"] = "1"
    procs.append(start_worker(env, tmp_path / "w1.log"))
    procs.append(start_worker(env, tmp_path / "w2.log"))
    wait_workers(rconn, 2)
    with TestClient(create_app(make_settings(redis_srv, data_dir, abandoned_retries=1))) as c:
        job_id = _submit(c)
        wait_status(c, job_id, ("running",), AUTH_A)
        _kill_worker_running(c, rconn, procs, job_id)
        body = wait_status(c, job_id, ("succeeded", "failed"), AUTH_A, timeout=40)
        assert body["status"] == "succeeded" and body["attempts"] == 2, body


def test_job_over_its_timeout_fails(env, procs, rconn, tmp_path, redis_srv, data_dir):
    env["PLANA3R_SIM_STAGE_S"] = "0.6"
    procs.append(start_worker(env, tmp_path / "w.log"))
    wait_workers(rconn, 1)
    with TestClient(create_app(make_settings(redis_srv, data_dir, job_timeout_s=2))) as c:
        job_id = _submit(c)
        body = wait_status(c, job_id, ("failed", "succeeded"), AUTH_A, timeout=30)
        assert body["status"] == "failed" and body["error"]["type"].endswith("/job-timeout"), body
        assert procs[0].poll() is None
        nxt = _submit(c)  # the worker is still usable
        assert wait_status(c, nxt, ("failed", "succeeded"), AUTH_A, timeout=30)["status"] == "failed"


def test_queued_job_survives_redis_restart_with_aof(env, procs, rconn, tmp_path, redis_srv, data_dir):
    with TestClient(create_app(make_settings(redis_srv, data_dir))) as c:
        job_id = _submit(c)  # no worker yet: it stays queued
        redis_srv.kill()  # SIGKILL: only what the AOF (appendfsync always) holds survives
        redis_srv.start()
        procs.append(start_worker(env, tmp_path / "w.log"))
        body = wait_status(c, job_id, ("succeeded", "failed"), AUTH_A, timeout=40)
        assert body["status"] == "succeeded", body


def test_50_concurrent_submissions_two_workers_none_lost(env, procs, rconn, tmp_path, redis_srv, data_dir):
    port = free_port()
    api_env = dict(env, PLANA3R_RATE_LIMIT_PER_MINUTE="1000")
    procs.append(start_api(api_env, tmp_path / "api.log", port))
    procs.append(start_worker(env, tmp_path / "w1.log"))
    procs.append(start_worker(env, tmp_path / "w2.log"))
    base = f"http://127.0.0.1:{port}"
    wait_http(base + "/readyz")
    wait_workers(rconn, 2)

    def one(k: int) -> str:
        with httpx.Client(base_url=base, headers=AUTH_A, timeout=30) as cl:
            r = cl.post(
                "/v1/jobs",
                files=_files(2),
                data={"intrinsics": json.dumps(intr())},
                headers={"Idempotency-Key": f"load-{k}"},
            )
            assert r.status_code == 202, r.text
            return r.json()["id"]

    with ThreadPoolExecutor(10) as pool:
        ids = list(pool.map(one, range(50)))
    assert len(set(ids)) == 50
    done: dict[str, str] = {}
    workers_seen = set()
    with httpx.Client(base_url=base, headers=AUTH_A) as cl:
        deadline = time.time() + 90
        while len(done) < 50 and time.time() < deadline:
            for jid in ids:
                if jid in done:
                    continue
                b = cl.get(f"/v1/jobs/{jid}").json()
                if b["status"] in ("succeeded", "failed", "canceled"):
                    done[jid] = b["status"]
            time.sleep(0.2)
    assert len(done) == 50, f"{50 - len(done)} jobs lost"
    assert set(done.values()) == {"succeeded"}
    for key in rconn.scan_iter(match="rq:job:*-a1"):
        workers_seen.add(rconn.hget(key, "worker_name"))
    assert len(workers_seen - {None}) == 2, workers_seen  # both workers took jobs
    assert sum(1 for _ in (data_dir / "jobs").iterdir()) >= 50


def test_heic_and_portrait_jpeg_without_intrinsics_succeed(env, procs, rconn, tmp_path, redis_srv, data_dir):
    """No intrinsics for `tiny`: the worker reads each photo's EXIF from the stored bytes (a HEIC made with
    pillow-heif, a JPEG with EXIF orientation 6), applies the orientation, and says where K came from."""
    import numpy as np

    rng = np.random.default_rng(0)
    px = (rng.random((96, 128, 3)) * 255).astype(np.uint8)
    files = [
        ("images", ("a.heic", exif_photo(px, fmt="HEIF", focal_35mm=26), "image/heic")),
        ("images", ("b.jpg", exif_photo(px, orientation=6), "image/jpeg")),
    ]
    procs.append(start_worker(env, tmp_path / "w.log"))
    wait_workers(rconn, 1)
    with TestClient(create_app(make_settings(redis_srv, data_dir))) as c:
        r = c.post("/v1/jobs", files=files, headers=AUTH_A)
        assert r.status_code == 202, r.text
        body = wait_status(c, r.json()["id"], ("succeeded", "failed"), AUTH_A)
        assert body["status"] == "succeeded", (body, _log_tail(tmp_path / "w.log"))
        views = c.get(body["links"]["result"], headers=AUTH_A).json()["views"]
    assert [v["intrinsics_source"] for v in views] == ["exif", "prior"]
    assert (views[0]["width"], views[0]["height"]) == (128, 96)
    assert (views[1]["width"], views[1]["height"]) == (96, 128)  # upright: portrait
    assert views[0]["K"][0][0] == pytest.approx(26 * 160 / 43.27, rel=0.01)  # diagonal of 128 x 96: 160
    f = 26 * 160 / 43.27  # the prior: a 26 mm-equivalent camera on the diagonal (160 px), either way up
    np.testing.assert_allclose(views[1]["K"], [[f, 0.0, 47.5], [0.0, f, 63.5], [0.0, 0.0, 1.0]], rtol=1e-9)
