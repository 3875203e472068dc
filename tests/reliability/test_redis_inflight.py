"""Formerly an open issue, fixed in worker/ (workers now ride out the outage). Run alone with

    .venv/bin/pytest tests/reliability/test_redis_inflight.py

Before the fix: Redis SIGKILLed and restarted (AOF) while jobs are *running*: the job function's Redis
writes (progress, cancel check, the final status, the running-set cleanup in `finally`) raise
`redis.ConnectionError`, which escapes `worker.tasks.run_job`; RQ's own failure handling then needs Redis
too, so `SimpleWorker.work()` logs "found an unhandled exception, quitting..." and `plana3r worker` exits --
with status 0, so a supervisor with restart-on-failure would not restart it. The reaper re-queues the job
once Redis is back, but with every worker gone it waits in the queue until a worker is started again by
hand. Expected: the workers survive a short Redis outage and every job completes (re-run if needed).
"""

from __future__ import annotations

import time

from rel_helpers import record, report, submit
from test_faults import _complete_result, _live_workers, _wait_final, stack  # noqa: F401  (fixture)


def test_redis_restart_with_jobs_in_flight(stack, redis_srv, rconn, tmp_path):  # noqa: F811
    client, fleet = stack(PLANA3R_FAULT_STAGE_S="0.1")
    fleet.start(2)
    jobs = [submit(client).json()["id"] for _ in range(10)]
    running = lambda: any(record(rconn, j).get("status") == "running" for j in jobs)  # noqa: E731
    from rel_helpers import wait_until

    wait_until(running, 30, "a job running")
    redis_srv.kill()
    time.sleep(1.5)
    redis_srv.start()
    finals = {j: _wait_final(client, j, 60)["status"] for j in jobs}
    report("redis_restart_inflight", jobs=len(jobs), workers_alive=fleet.alive(), statuses=finals)
    assert fleet.alive() == 2, fleet.logs()
    assert all(s == "succeeded" for s in finals.values()), finals
