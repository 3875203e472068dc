"""One load-and-fault run with the shipped defaults (issue 14.6): Redis with `appendfsync everysec` (as
`plana3r serve` and compose run it), the default rate limit (60 submissions per key per minute), heartbeat
(2 s), worker TTL (10 s), reaper interval (2 s), Retry-After (30 s), queue limit (100) -- none of the
suite's speed-ups. 2 keys x 45 jobs from 6 clients, 2 workers, one worker SIGKILLed mid-run; then key A
submits until it gets its 429 (at most 60 in a minute window). Figures: docs/reliability.md ("Shipped
defaults")."""

from __future__ import annotations

import os
import statistics
import threading
import time

import httpx
import pytest
from rel_helpers import (
    AUTH_A,
    AUTH_B,
    HERE,
    KEY_A,
    KEY_B,
    REPO,
    RedisServer,
    good_form,
    record,
    report,
    sigkill,
    start_api,
    svc_helpers,
    wait_until,
)

PER_KEY = 45  # under the default rate limit (60 per key per minute) and queue limit (100) together
CLIENTS_PER_KEY = 3
RATE_LIMIT = 60


@pytest.fixture()
def everysec_redis(tmp_path):
    srv = RedisServer(tmp_path / "redis", appendfsync="everysec")
    srv.start()
    yield srv
    srv.stop()


def _env(redis_url: str, data_dir) -> dict[str, str]:
    env = svc_helpers.service_env(redis_url, data_dir, PLANA3R_PIPELINE="rel_backends:FaultBackend")
    for k in ("PLANA3R_WORKER_HEARTBEAT_S", "PLANA3R_WORKER_TTL_S", "PLANA3R_REAPER_INTERVAL_S"):
        env.pop(k)  # the shipped defaults
    env.update(
        PLANA3R_API_KEYS=f"{KEY_A},{KEY_B}",
        PLANA3R_FAULT_STAGE_S="0.05",
        PYTHONPATH=os.pathsep.join([str(REPO), str(HERE)]),
    )
    return env


def test_load_and_worker_kill_with_shipped_defaults(everysec_redis, tmp_path):
    import redis

    rconn = redis.Redis.from_url(everysec_redis.url, decode_responses=True)
    env = _env(everysec_redis.url, tmp_path / "data")
    api = start_api(env, tmp_path / "api.log")
    procs = [svc_helpers.start_worker(env, tmp_path / f"w{k}.log") for k in range(2)]
    accepted: list[str] = []
    submit_ms: list[float] = []
    codes: dict[int, int] = {}
    lock = threading.Lock()
    try:
        svc_helpers.wait_workers(rconn, 2, timeout=120)

        def client(auth: dict[str, str], n: int) -> None:
            with httpx.Client(base_url=api.url, timeout=60) as http:
                for _ in range(n):
                    files, data = good_form(2)
                    t0 = time.perf_counter()
                    r = http.post("/v1/jobs", files=files, data=data, headers=auth)
                    with lock:
                        codes[r.status_code] = codes.get(r.status_code, 0) + 1
                        if r.status_code == 202:
                            accepted.append(r.json()["id"])
                            submit_ms.append((time.perf_counter() - t0) * 1000)

        t_start = time.time()
        threads = [
            threading.Thread(target=client, args=(auth, PER_KEY // CLIENTS_PER_KEY))
            for auth in (AUTH_A, AUTH_B)
            for _ in range(CLIENTS_PER_KEY)
        ]
        for t in threads:
            t.start()
        running = wait_until(
            lambda: next((j for j in list(accepted) if record(rconn, j).get("status") == "running"), None),
            60,
            "a running job",
            0.02,
        )
        victim_name = record(rconn, running)["worker"]
        victim = next(p for p in procs if str(p.pid) in victim_name.split("."))
        sigkill(victim)
        killed_at = time.time()
        procs.append(svc_helpers.start_worker(env, tmp_path / "w-replacement.log"))  # what a supervisor does
        for t in threads:
            t.join(300)
        submit_wall = time.time() - t_start
        assert codes == {202: 2 * PER_KEY}, codes
        # key A's posts up to its 429 must find room in the queue (limit 100), or a 503 answers first: on a
        # fast machine all 90 submissions are queued before the workers have drained any.  The window is a
        # calendar minute, so if one ends meanwhile key A may post the rest of this one and a whole new one
        room = 2 * RATE_LIMIT - PER_KEY + 1
        wait_until(lambda: rconn.llen("rq:queue:plana3r-tiny") <= 100 - room, 120, "room in the queue", 0.05)
        extra = 0  # key A until its 429 (the window is a calendar minute: at most 2 x 60 posts)
        for _ in range(2 * RATE_LIMIT + 1):
            files, data = good_form(2)
            over = httpx.post(api.url + "/v1/jobs", files=files, data=data, headers=AUTH_A, timeout=60)
            if over.status_code != 202:
                break
            accepted.append(over.json()["id"])
            extra += 1
        assert over.status_code == 429 and int(over.headers["Retry-After"]) >= 1, over.text
        assert over.json()["type"].endswith("/rate-limited")

        def all_final():
            return all(
                record(rconn, j).get("status") in ("succeeded", "failed", "canceled") for j in accepted
            )

        wait_until(all_final, 300, "every job finished", 0.2)
        killed_job_done = float(record(rconn, running)["finished_at"]) - killed_at
        statuses = [record(rconn, j)["status"] for j in accepted]
        attempts = [int(record(rconn, j).get("attempts") or 0) for j in accepted]
        assert statuses.count("succeeded") == len(accepted), {s: statuses.count(s) for s in set(statuses)}
        assert record(rconn, running)["attempts"] == "2"
        metrics = httpx.get(api.url + "/metrics").text
        assert 'status="500"' not in metrics
        report(
            "shipped_defaults",
            jobs=len(accepted),
            succeeded=statuses.count("succeeded"),
            lost=len(accepted) - statuses.count("succeeded"),
            rerun_after_kill=sum(a > 1 for a in attempts),
            killed_job_finished_after_s=round(killed_job_done, 1),
            submit_wall_s=round(submit_wall, 1),
            submit_ms_p50=round(statistics.median(submit_ms), 1),
            submit_ms_p95=round(sorted(submit_ms)[int(0.95 * (len(submit_ms) - 1))], 1),
            accepted_before_429=extra,
            retry_after_s=int(over.headers["Retry-After"]),
        )
    finally:
        api.stop()
        svc_helpers.stop_procs(procs)
        rconn.close()
