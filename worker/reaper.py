"""Recovery of jobs whose worker died, and removal of expired artifacts: worker-side housekeeping.

A worker refreshes `P:worker:{name}` every `worker_heartbeat_s` (from a thread, also while a job runs) with
a TTL of `worker_ttl_s`. Every worker also runs a `Housekeeper` thread that, every `reaper_interval_s` and
under a Redis lock (one process at a time), looks at the running jobs: one whose worker's heartbeat is gone
(or whose live worker moved on to another job) is re-queued while `abandoned_retries` allows, else marked
failed (`worker-lost`). A job therefore never stays `running` much longer than worker_ttl_s +
reaper_interval_s after its worker died, provided one worker is alive (a supervisor -- `plana3r serve`,
compose, systemd -- restarts dead workers; a restarted worker reaps at once). API reads never write.
"""

from __future__ import annotations

import logging
import threading
import time

import redis

from jobs import lifecycle
from jobs.metrics import JobMetricsWriter
from jobs.problems import problem_body
from jobs.results import ResultStore
from jobs.settings import Settings
from jobs.store import JobRecord, JobStore

logger = logging.getLogger(__name__)


def is_abandoned(store: JobStore, settings: Settings, rec: JobRecord) -> bool:
    """Whether running job `rec` has lost its worker (a dead heartbeat, or a live worker on another job)."""
    if rec.status != "running":
        return False
    if rec.worker and store.worker_alive(rec.worker):
        current = store.worker_current_job(rec.worker)
        recent = rec.started_at is not None and time.time() - rec.started_at < 3 * settings.worker_heartbeat_s
        if current == rec.id or recent or current is None:
            return False
        # the worker is alive but no longer running this job (it lost it): treat the job as abandoned
    if rec.started_at and time.time() - rec.started_at < 1.0:
        return False  # the start and the heartbeat are written back to back
    # Redis restarted recently: heartbeat keys may have expired while it was down; give live workers time
    # to write theirs again before calling anyone dead
    return store.redis_uptime_s() >= 2 * settings.worker_ttl_s


def requeue_or_fail(store: JobStore, raw: redis.Redis, settings: Settings, rec: JobRecord) -> str:
    """Re-queue an abandoned job while retries allow, else fail it. Returns its new status."""
    now = time.time()
    if rec.attempts <= settings.abandoned_retries:
        prev = store.transition(
            rec.id, "queued", ("running",), stage="queued", fraction=0.0, worker="", requeued_at=now
        )
        if prev:
            store.clear_running(rec.id)
            lifecycle.enqueue(raw, settings, rec.id, rec.model, rec.attempts + 1)
            logger.warning(
                "job %s: worker %s died; re-queued (attempt %d)", rec.id, rec.worker, rec.attempts + 1
            )
        return "queued"
    err = problem_body(
        "worker-lost",
        f"the worker running this job stopped during stage {rec.stage!r}",
        instance=f"/v1/jobs/{rec.id}",
    )
    prev = store.transition(rec.id, "failed", ("running",), error=err, finished_at=now)
    if prev:
        store.clear_running(rec.id)
        store.set_ttl(rec.id, settings.result_ttl_s)
        JobMetricsWriter(store.redis, settings.queue_prefix).record("failed", None, "worker-lost")
        logger.warning("job %s: worker %s died; marked failed", rec.id, rec.worker)
    return "failed"


def reap_abandoned(store: JobStore, raw: redis.Redis, settings: Settings) -> int:
    """One pass over running jobs (under a lock, so only one process does it at a time)."""
    if not store.try_lock("reaper", int(max(settings.reaper_interval_s, 0.5) * 1000)):
        return 0
    n = 0
    for job_id in store.queue_ids_running():
        rec = store.get(job_id)
        if rec is None or rec.status != "running":
            store.clear_running(job_id)
            continue
        if is_abandoned(store, settings, rec):
            requeue_or_fail(store, raw, settings, rec)
            n += 1
    return n


class Housekeeper:
    """A daemon thread running the reaper and the cleaner periodically (in every worker)."""

    def __init__(self, settings: Settings, results: ResultStore):
        self.settings = settings
        self.results = results
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="plana3r-housekeeper", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()

    def _loop(self) -> None:
        text, raw = lifecycle.connect(self.settings.redis_url)
        store = JobStore(text, self.settings.queue_prefix)
        last_clean = 0.0
        while True:
            try:
                reap_abandoned(store, raw, self.settings)
                if time.time() - last_clean > self.settings.cleaner_interval_s:
                    if store.try_lock("cleaner", int(self.settings.cleaner_interval_s * 1000)):
                        lifecycle.clean_expired(store, self.results)
                    last_clean = time.time()
            except redis.RedisError as exc:
                logger.debug("housekeeper: Redis unavailable (%s)", exc)
            except Exception:
                logger.exception("housekeeper pass failed")
            if self._stop.wait(self.settings.reaper_interval_s):
                return
