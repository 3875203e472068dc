"""Load: 200 jobs from 20 concurrent clients against 2 real workers (the fault-injection backend with no
delays: the service's own overhead only) and a real uvicorn API process over TCP.

Clients behave like good clients: one Idempotency-Key per job, retried with the same key after 503
(queue full, default max_queue_length 100 -- back-pressure is part of the run) or a connection error.
Checks: 200 accepted, 200 succeeded, 0 lost, 0 duplicated (each job executed exactly once according to the
workers' own journal, one attempt each), every job listed for its owner. Figures: submit and status
latency p50/p95 while the workers are busy, throughput, 503 retries.
"""

from __future__ import annotations

import statistics
import threading
import time
import uuid

import httpx
import pytest
from rel_helpers import (
    AUTH_A,
    AUTH_B,
    good_form,
    record,
    report,
    stack_env,
    start_api,
    workers,
)

N_CLIENTS = 20
JOBS_PER_CLIENT = 10
N_JOBS = N_CLIENTS * JOBS_PER_CLIENT


def _pct(xs: list[float], q: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, round(q * (len(xs) - 1)))]


@pytest.fixture()
def load_stack(redis_srv, data_dir, rconn, tmp_path):
    rconn.flushdb()
    journal = tmp_path / "journal.txt"
    env = stack_env(
        redis_srv.url,
        data_dir,
        PLANA3R_PIPELINE="rel_backends:FaultBackend",
        PLANA3R_FAULT_JOURNAL=str(journal),
        PLANA3R_RETRY_AFTER_S="1",
    )
    api = start_api(env, tmp_path / "api.log")
    try:
        with workers(env, tmp_path, 2, rconn) as procs:
            yield api, procs, journal
    finally:
        api.stop()


def test_200_jobs_20_clients_2_workers(load_stack, rconn):
    api, procs, journal = load_stack
    submit_ms: list[float] = []
    status_ms: list[float] = []
    retries = {"503": 0, "429": 0, "conn": 0}
    accepted: dict[str, str] = {}  # job id -> idempotency key
    owners: dict[str, str] = {}
    errors: list[str] = []
    lock = threading.Lock()
    busy = threading.Event()

    def client_main(c: int) -> None:
        auth = AUTH_A if c % 2 == 0 else AUTH_B
        mine: list[str] = []
        with httpx.Client(base_url=api.url, timeout=30) as http:
            for _ in range(JOBS_PER_CLIENT):
                key = uuid.uuid4().hex
                files, data = good_form(2)
                for _attempt in range(200):
                    t0 = time.perf_counter()
                    try:
                        r = http.post(
                            "/v1/jobs", files=files, data=data, headers={**auth, "Idempotency-Key": key}
                        )
                    except httpx.TransportError:
                        with lock:
                            retries["conn"] += 1
                        time.sleep(0.2)
                        continue
                    dt = (time.perf_counter() - t0) * 1000
                    if r.status_code in (503, 429):
                        with lock:
                            retries[str(r.status_code)] += 1
                        time.sleep(min(float(r.headers.get("retry-after", "1")), 1.0))
                        continue
                    if r.status_code not in (200, 202):
                        with lock:
                            errors.append(f"POST {r.status_code} {r.text[:200]}")
                        break
                    with lock:
                        if busy.is_set():
                            submit_ms.append(dt)
                        accepted[r.json()["id"]] = key
                        owners[r.json()["id"]] = auth["Authorization"]
                    mine.append(r.json()["id"])
                    break
            # poll until every job of this client is finished
            pending = set(mine)
            deadline = time.time() + 240
            while pending and time.time() < deadline:
                for job in sorted(pending):
                    t0 = time.perf_counter()
                    r = http.get(f"/v1/jobs/{job}", headers=auth)
                    dt = (time.perf_counter() - t0) * 1000
                    if busy.is_set():
                        with lock:
                            status_ms.append(dt)
                    if r.status_code != 200:
                        with lock:
                            errors.append(f"GET {r.status_code} {r.text[:200]}")
                        pending.discard(job)
                    elif r.json()["status"] in ("succeeded", "failed", "canceled"):
                        pending.discard(job)
                time.sleep(0.25)

    def watch_busy() -> None:
        """`busy` is set while a worker is running a job (the latency window the issue asks about)."""
        while not done.is_set():
            running = rconn.scard("plana3r:running") > 0 or rconn.llen("rq:queue:plana3r-tiny") > 0
            busy.set() if running else busy.clear()
            time.sleep(0.02)

    done = threading.Event()
    watcher = threading.Thread(target=watch_busy, daemon=True)
    watcher.start()
    t0 = time.perf_counter()
    threads = [threading.Thread(target=client_main, args=(c,)) for c in range(N_CLIENTS)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(300)
    wall = time.perf_counter() - t0
    done.set()

    assert not errors, errors[:5]
    assert len(accepted) == N_JOBS, len(accepted)
    assert len(set(accepted.values())) == N_JOBS
    statuses = {j: record(rconn, j).get("status") for j in accepted}
    succeeded = sum(s == "succeeded" for s in statuses.values())
    attempts = [int(record(rconn, j).get("attempts") or 0) for j in accepted]
    starts = [ln.split()[1] for ln in journal.read_text().splitlines() if ln.startswith("start")]
    lost = N_JOBS - succeeded
    duplicated = len(starts) - len(set(starts))
    assert succeeded == N_JOBS, {s: list(statuses.values()).count(s) for s in set(statuses.values())}
    assert lost == 0 and duplicated == 0 and set(starts) == set(accepted)
    assert attempts == [1] * N_JOBS
    # every job is listed for its owner, and only there
    for auth in (AUTH_A, AUTH_B):
        listed: list[str] = []
        cursor = None
        with httpx.Client(base_url=api.url, timeout=30) as http:
            while True:
                params = {"limit": 100, **({"cursor": cursor} if cursor else {})}
                page = http.get("/v1/jobs", params=params, headers=auth).json()
                listed += [j["id"] for j in page["data"]]
                cursor = page["next_cursor"]
                if not cursor:
                    break
        expected = {j for j, o in owners.items() if o == auth["Authorization"]}
        assert sorted(listed) == sorted(expected)
    assert all(p.poll() is None for p in procs)
    assert len(submit_ms) > 20 and len(status_ms) > 100, (len(submit_ms), len(status_ms))
    report(
        "load",
        jobs=N_JOBS,
        clients=N_CLIENTS,
        workers=2,
        accepted=len(accepted),
        succeeded=succeeded,
        lost=lost,
        duplicated=duplicated,
        retries_503=retries["503"],
        retries_429=retries["429"],
        retries_conn=retries["conn"],
        wall_s=round(wall, 1),
        jobs_per_s=round(N_JOBS / wall, 1),
        submit_ms_p50=round(statistics.median(submit_ms), 1),
        submit_ms_p95=round(_pct(submit_ms, 0.95), 1),
        submit_samples=len(submit_ms),
        status_ms_p50=round(statistics.median(status_ms), 1),
        status_ms_p95=round(_pct(status_ms, 0.95), 1),
        status_samples=len(status_ms),
    )
