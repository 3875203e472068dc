"""Fault injection with real processes: a private redis-server (AOF, fsync always), real `plana3r worker`
processes running the fault-injection backend (tests/reliability/rel_backends.py), the API in-process.

- a worker SIGKILLed in each of the 7 stages: the job is re-run once on a surviving worker (or ends failed
  `worker-lost` once its retry is used up) -- never stuck in `running`; the next job runs;
- Redis SIGKILLed and restarted from its AOF, with jobs queued and with jobs in flight: they all complete;
- the result store full (tmpfs) or read-only (remount): the job fails with a clear error, nothing partial
  is served, and the worker goes on with the next job once the store is healthy again;
- a job exceeding its timeout: failed `job-timeout`, the worker survives and runs the next job.
"""

from __future__ import annotations

import contextlib
import json
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from rel_helpers import (
    AUTH_A,
    assert_problem,
    files_of,
    intr,
    make_settings,
    png_bytes,
    record,
    report,
    sigkill,
    stack_env,
    submit,
    svc_helpers,
    wait_until,
)

from service.app import create_app

STAGES = ("preprocess", "encode", "decode", "primitives", "merge", "segment", "export")
STAGE_S = 0.25
FAULT = "rel_backends:FaultBackend"


def _pid(worker_name: str) -> int:
    return int(worker_name.rsplit(".", 2)[1])  # host.pid.random


def _live_workers(rconn) -> set[str]:
    return {k.split(":", 2)[2] for k in rconn.scan_iter(match="plana3r:worker:*")}


class Fleet:
    """Worker processes of one test, replaceable, all stopped at the end."""

    def __init__(self, env: dict[str, str], log_dir: Path, rconn) -> None:
        self.env, self.log_dir, self.rconn = env, log_dir, rconn
        self.procs: list[subprocess.Popen] = []
        self.n = 0

    def start(self, k: int = 1) -> None:
        before = _live_workers(self.rconn)
        for _ in range(k):
            self.n += 1
            self.procs.append(svc_helpers.start_worker(self.env, self.log_dir / f"worker-{self.n}.log"))
        wait_until(lambda: len(_live_workers(self.rconn) - before) >= k, 120, "workers up", 0.1)

    def by_name(self, name: str) -> subprocess.Popen:
        pid = _pid(name)
        return next(p for p in self.procs if p.pid == pid)

    def kill(self, name: str) -> None:
        proc = self.by_name(name)
        sigkill(proc)
        self.procs.remove(proc)

    def alive(self) -> int:
        return sum(p.poll() is None for p in self.procs)

    def stop(self) -> None:
        svc_helpers.stop_procs(self.procs)

    def logs(self) -> str:
        return "\n".join(p.read_text(errors="replace")[-1500:] for p in sorted(self.log_dir.glob("*.log")))


@pytest.fixture()
def stack(redis_srv, data_dir, rconn, tmp_path):
    """`make(**env)` -> (client, fleet): the API in-process and a worker fleet with the fault backend."""
    opened: list = []

    def make(store: Path | None = None, api_settings: dict | None = None, **env: str):
        rconn.flushdb()
        store = store or data_dir
        env = stack_env(redis_srv.url, store, PLANA3R_PIPELINE=FAULT, **env)
        s = make_settings(redis_srv, store, pipeline=FAULT, max_queue_length=10_000, **(api_settings or {}))
        cm = TestClient(create_app(s))
        client = cm.__enter__()
        fleet = Fleet(env, tmp_path, rconn)
        opened.append((cm, fleet))
        return client, fleet

    yield make
    for cm, fleet in opened:
        fleet.stop()
        cm.__exit__(None, None, None)


def _wait_final(client, job_id: str, timeout: float) -> dict:
    return svc_helpers.wait_status(client, job_id, ("succeeded", "failed", "canceled"), AUTH_A, timeout)


def _complete_result(client, job_id: str) -> dict:
    r = client.get(f"/v1/jobs/{job_id}/result", headers=AUTH_A)
    assert r.status_code == 200, r.text
    body = r.json()
    assert "partial" not in body and body["counts"]["views"] == 2, body  # never the half-written file
    return body


# ---------------------------------------------------------------- worker SIGKILL


def test_worker_sigkill_in_every_stage(stack, rconn, tmp_path):
    journal = tmp_path / "journal.txt"
    client, fleet = stack(PLANA3R_FAULT_STAGE_S=str(STAGE_S), PLANA3R_FAULT_JOURNAL=str(journal))
    fleet.start(2)
    rows = []
    for stage in STAGES:
        job = submit(client).json()["id"]

        def in_stage(job=job, stage=stage):
            rec = record(rconn, job)
            return rec if rec.get("status") == "running" and rec.get("stage") == stage else None

        rec = wait_until(in_stage, 30, f"job in {stage}", 0.02)
        killed_at = time.time()
        fleet.kill(rec["worker"])
        final = _wait_final(client, job, 30)
        recovered_s = time.time() - killed_at
        assert final["status"] == "succeeded", (stage, final, fleet.logs())
        assert final["attempts"] == 2, final  # re-run once, on another worker
        _complete_result(client, job)
        rows.append({"stage": stage, "outcome": "re-run, succeeded", "recovered_s": round(recovered_s, 2)})
        fleet.start(1)  # replace the killed worker
    # the retry budget used up: killed on both attempts -> failed worker-lost, never left running
    job = submit(client).json()["id"]
    for attempt in (1, 2):

        def running_attempt(job=job, attempt=attempt):
            rec = record(rconn, job)
            ok = rec.get("status") == "running" and rec.get("attempts") == str(attempt)
            return rec if ok and rec.get("stage") == "merge" else None

        rec = wait_until(running_attempt, 30, f"attempt {attempt} running", 0.02)
        killed_at = time.time()
        fleet.kill(rec["worker"])
        fleet.start(1)
    final = _wait_final(client, job, 30)
    assert final["status"] == "failed" and final["error"]["type"].endswith("/worker-lost"), final
    assert "merge" in final["error"]["detail"]
    assert_problem(client.get(f"/v1/jobs/{job}/scene.glb", headers=AUTH_A), 409)
    rows.append(
        {
            "stage": "merge (x2)",
            "outcome": "failed worker-lost",
            "recovered_s": round(time.time() - killed_at, 2),
        }
    )
    # the next job runs, once, on the surviving fleet
    nxt = submit(client).json()["id"]
    final = _wait_final(client, nxt, 30)
    assert final["status"] == "succeeded" and final["attempts"] == 1
    assert fleet.alive() == 2
    starts = [ln.split()[1] for ln in journal.read_text().splitlines() if ln.startswith("start")]
    assert starts.count(nxt) == 1
    report("worker_sigkill", kills=len(STAGES) + 2, stuck=0, rows=rows)


# ---------------------------------------------------------------- Redis crash + AOF restart


def test_redis_killed_and_restarted_with_aof(stack, redis_srv, rconn, tmp_path):
    """Jobs queued when Redis is SIGKILLed survive in the AOF and complete after the restart; during the
    outage the API answers 503 + Retry-After; idle workers ride out an outage. (Jobs *in flight* during an
    outage: test_redis_inflight.py.)"""
    journal = tmp_path / "journal.txt"
    client, fleet = stack(PLANA3R_FAULT_STAGE_S="0.05", PLANA3R_FAULT_JOURNAL=str(journal))
    queued = [submit(client).json()["id"] for _ in range(20)]
    assert rconn.llen("rq:queue:plana3r-tiny") == 20
    redis_srv.kill()
    r = submit(client)  # the API during the outage: a clean 503, not a 500
    assert_problem(r, 503)
    assert int(r.headers["retry-after"]) >= 1
    assert client.get("/readyz").status_code == 503
    redis_srv.start()  # same port, same dir: replays the AOF
    assert rconn.llen("rq:queue:plana3r-tiny") == 20  # every queued job is back
    assert all(record(rconn, j)["status"] == "queued" for j in queued)
    fleet.start(2)
    finals = {j: _wait_final(client, j, 90) for j in queued}
    # a second crash while the workers are idle: they reconnect by themselves and take new work
    time.sleep(1.0)  # the job function's last writes come just after the record says succeeded
    redis_srv.kill()
    time.sleep(1.0)
    redis_srv.start()
    later = [submit(client).json()["id"] for _ in range(5)]
    finals.update({j: _wait_final(client, j, 60) for j in later})
    bad = {j: f["status"] for j, f in finals.items() if f["status"] != "succeeded"}
    assert not bad, (bad, fleet.logs())
    for j in queued[:2] + later[:2]:
        _complete_result(client, j)
    assert fleet.alive() == 2, fleet.logs()
    starts = [ln.split()[1] for ln in journal.read_text().splitlines() if ln.startswith("start")]
    assert sorted(starts) == sorted(queued + later)  # each ran exactly once
    report(
        "redis_restart",
        queued_at_crash=len(queued),
        submitted_after_second_crash=len(later),
        succeeded=len(finals) - len(bad),
        lost=len(bad),
        duplicated=len(starts) - len(set(starts)),
    )


# ---------------------------------------------------------------- result store full / read-only


@contextlib.contextmanager
def tmpfs(path: Path, size: str) -> Iterator[Path]:
    path.mkdir(parents=True, exist_ok=True)
    r = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)], capture_output=True
    )
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here (needs root/CAP_SYS_ADMIN): {r.stderr.decode().strip()}")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], check=False)


def _fill(store: Path) -> Path:
    filler = store / "filler"
    with open(filler, "wb") as f:
        try:
            while True:
                f.write(b"\0" * 65536)
                f.flush()
        except OSError:
            pass
    return filler


def _no_partial_artifacts(client, store: Path, job: str, final: dict) -> None:
    assert final["status"] == "failed", final
    assert final["links"].get("result") is None and final["links"].get("scene_glb") is None
    assert not final["links"]["views"]
    for path in ("result", "scene.glb", "primitives.ply", "views/0/depth.png"):
        assert_problem(client.get(f"/v1/jobs/{job}/{path}", headers=AUTH_A), 409)
    jd = store / "jobs" / job
    assert not (jd / "artifacts").exists()
    assert not list(jd.glob(".artifacts-*")), list(jd.iterdir())  # the temp folder was removed


def test_result_store_full(stack, tmp_path):
    with tmpfs(tmp_path / "full", "3m") as store:
        client, fleet = stack(store=store)
        job = submit(client).json()["id"]  # inputs written while there is room
        filler = _fill(store)
        r = submit(client)  # a new upload while the store is full: refused cleanly
        body = assert_problem(r, 503)
        assert "store" in body["detail"] and int(r.headers["retry-after"]) >= 1
        fleet.start(1)
        final = _wait_final(client, job, 30)
        _no_partial_artifacts(client, store, job, final)
        detail = final["error"]["detail"]
        assert "No space left on device" in detail and "export" in detail, detail
        filler.unlink()
        nxt = submit(client).json()["id"]
        assert _wait_final(client, nxt, 30)["status"] == "succeeded"
        _complete_result(client, nxt)
        assert fleet.alive() == 1
        report("store_full", job_status=final["status"], error=detail, next_job="succeeded")


def test_result_store_read_only(stack, tmp_path):
    with tmpfs(tmp_path / "ro", "16m") as store:
        client, fleet = stack(store=store)
        job = submit(client).json()["id"]
        subprocess.run(["mount", "-o", "remount,ro", str(store)], check=True)
        try:
            r = submit(client)
            assert_problem(r, 503)
            fleet.start(1)
            final = _wait_final(client, job, 30)
        finally:
            subprocess.run(["mount", "-o", "remount,rw", str(store)], check=True)
        _no_partial_artifacts(client, store, job, final)
        detail = final["error"]["detail"]
        assert "Read-only file system" in detail, detail
        nxt = submit(client).json()["id"]
        assert _wait_final(client, nxt, 30)["status"] == "succeeded"
        assert fleet.alive() == 1
        report("store_read_only", job_status=final["status"], error=detail, next_job="succeeded")


# ---------------------------------------------------------------- job timeout


def test_job_exceeding_its_timeout(stack):
    client, fleet = stack(
        api_settings={"job_timeout_s": 2}, PLANA3R_FAULT_HANG_IMAGES="3", PLANA3R_FAULT_HANG_S="60"
    )
    fleet.start(1)
    files = files_of(*[png_bytes() for _ in range(3)])
    slow = client.post("/v1/jobs", files=files, data={"intrinsics": json.dumps(intr())}, headers=AUTH_A)
    slow_id = slow.json()["id"]
    t0 = time.time()
    final = _wait_final(client, slow_id, 30)
    took = time.time() - t0
    assert final["status"] == "failed" and final["error"]["type"].endswith("/job-timeout"), final
    assert took < 15, took
    assert_problem(client.get(f"/v1/jobs/{slow_id}/result", headers=AUTH_A), 409)
    nxt = submit(client).json()["id"]
    assert _wait_final(client, nxt, 30)["status"] == "succeeded"
    assert fleet.alive() == 1  # the same worker, still there
    report("job_timeout", timeout_s=2, failed_after_s=round(took, 2), next_job="succeeded")
