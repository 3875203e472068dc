"""Faults under `plana3r serve` (the one-command deployment, which supervises its workers): a worker SIGKILLed
mid-job, and Redis SIGKILLed + restarted (AOF) while jobs are running. Both end with every job succeeded
and the worker count restored."""

from __future__ import annotations

import subprocess
import sys
import time

import httpx
import pytest
from rel_helpers import (
    AUTH_A,
    REPO,
    free_port,
    good_form,
    record,
    report,
    stack_env,
    svc_helpers,
    wait_until,
)


def _live_workers(rconn) -> list[str]:
    return [k.split(":", 2)[2] for k in rconn.scan_iter(match="plana3r:worker:*")]


@pytest.fixture()
def served(redis_srv, rconn, tmp_path):
    rconn.flushdb()
    port = free_port()
    data = tmp_path / "data"
    env = stack_env(
        redis_srv.url, data, PLANA3R_PIPELINE="rel_backends:FaultBackend", PLANA3R_FAULT_STAGE_S="0.2"
    )
    log = tmp_path / "serve.log"
    cmd = [sys.executable, "-m", "plana3r_cli", "serve", "--port", str(port), "--workers", "2"]
    cmd += ["--data-dir", str(data)]
    with open(log, "wb") as out:
        proc = subprocess.Popen(cmd, env=env, cwd=REPO, stdout=out, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}"

    def up() -> bool:
        assert proc.poll() is None, log.read_text()[-3000:]
        try:
            return httpx.get(url + "/readyz", timeout=1).json().get("workers", 0) >= 2
        except (httpx.HTTPError, ValueError):
            return False

    wait_until(up, 120, "plana3r serve ready with 2 workers", 0.2)
    http = httpx.Client(base_url=url, timeout=30)
    yield http, proc, log
    http.close()
    svc_helpers.stop_procs([proc])


def _submit(http) -> str:
    files, data = good_form(2)
    r = http.post("/v1/jobs", files=files, data=data, headers=AUTH_A)
    assert r.status_code == 202, r.text
    return r.json()["id"]


def _final(http, job: str, timeout: float) -> dict:
    return svc_helpers.wait_status(http, job, ("succeeded", "failed", "canceled"), AUTH_A, timeout)


def test_serve_replaces_a_killed_worker(served, rconn):
    http, proc, log = served
    job = _submit(http)

    def running():
        rec = record(rconn, job)
        return rec if rec.get("status") == "running" and rec.get("stage") == "decode" else None

    rec = wait_until(running, 30, "job running", 0.02)
    pid = int(rec["worker"].rsplit(".", 2)[1])
    sigkill_t = time.time()
    subprocess.run(["kill", "-KILL", str(pid)], check=True)
    final = _final(http, job, 40)
    job_s = time.time() - sigkill_t
    assert final["status"] == "succeeded" and final["attempts"] == 2, final
    wait_until(
        lambda: (
            len(_live_workers(rconn)) >= 2
            and pid not in [int(n.rsplit(".", 2)[1]) for n in _live_workers(rconn)]
        ),
        60,
        "worker replaced",
    )
    assert "restarting it" in log.read_text()
    assert _final(http, _submit(http), 30)["status"] == "succeeded"
    replaced_s = time.time() - sigkill_t
    report(
        "serve_worker_kill",
        job_succeeded_after_s=round(job_s, 2),
        worker_replaced_within_s=round(replaced_s, 2),
    )


def test_serve_rides_out_redis_restart_with_jobs_running(served, redis_srv, rconn):
    http, proc, log = served
    jobs = [_submit(http) for _ in range(8)]
    wait_until(lambda: any(record(rconn, j).get("status") == "running" for j in jobs), 30, "a job running")
    redis_srv.kill()
    time.sleep(1.5)
    redis_srv.start()
    finals = {j: _final(http, j, 120)["status"] for j in jobs}
    assert all(s == "succeeded" for s in finals.values()), (finals, log.read_text()[-3000:])
    wait_until(lambda: len(_live_workers(rconn)) >= 2, 60, "2 workers again")
    assert proc.poll() is None
    attempts = [int(record(rconn, j).get("attempts") or 0) for j in jobs]
    report(
        "serve_redis_restart_inflight",
        jobs=len(jobs),
        succeeded=len(finals),
        reruns=sum(a > 1 for a in attempts),
    )
