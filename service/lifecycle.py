"""Job lifecycle operations shared by the API and the workers: enqueue, cancel, reap jobs of dead
workers, and remove expired artifacts.

RQ carries only `(job_id, attempt)` to a worker, with the JSON serializer and explicit job_timeout,
result_ttl and failure_ttl. Our own record (service.jobstore) is the source of truth.

Dead workers: a worker refreshes `P:worker:{name}` every `worker_heartbeat_s` (from a thread, also while a
job runs) with a TTL of `worker_ttl_s`. `reap_abandoned` (run periodically by every worker and every API
process, one at a time under a Redis lock, and lazily when a job is read) finds running jobs whose worker
key is gone: it re-queues them while `abandoned_retries` allows, else marks them failed (`worker-lost`).
A job therefore never stays `running` longer than about worker_ttl_s + reaper_interval_s after its worker
died.
"""

from __future__ import annotations

import logging
import threading
import time

import redis
from rq import Queue
from rq.exceptions import NoSuchJobError
from rq.job import Job
from rq.serializers import JSONSerializer

from service.jobstore import FINISHED, JobRecord, JobStore
from service.metrics import JobMetricsWriter
from service.problems import problem_body
from service.resultstore import ResultStore
from service.settings import Settings

logger = logging.getLogger(__name__)

TASK = "worker.tasks.run_job"


def connect(url: str, timeout_s: float = 5.0) -> tuple[redis.Redis, redis.Redis]:
    """(text, raw) connections: our records use decoded strings, RQ needs raw bytes."""
    text = redis.Redis.from_url(
        url,
        decode_responses=True,
        socket_timeout=timeout_s,
        socket_connect_timeout=timeout_s,
        health_check_interval=30,
    )
    # no health_check_interval on the raw pool: RQ's pubsub thread hangs on it at warm shutdown
    raw = redis.Redis.from_url(url, socket_timeout=timeout_s, socket_connect_timeout=timeout_s)
    return text, raw


def queue_name(settings: Settings, model: str) -> str:
    return f"{settings.queue_prefix}-{model}"


def get_queue(conn: redis.Redis, settings: Settings, model: str) -> Queue:
    return Queue(queue_name(settings, model), connection=conn, serializer=JSONSerializer)


def rq_job_id(job_id: str, attempt: int) -> str:
    return f"{job_id}-a{attempt}"


def enqueue(
    conn: redis.Redis, settings: Settings, job_id: str, model: str, attempt: int, pipeline=None
) -> None:
    """Queue attempt `attempt` of a job (into `pipeline` when given, to be executed by the caller)."""
    q = get_queue(conn, settings, model)
    q.enqueue(
        TASK,
        job_id,
        attempt,
        job_id=rq_job_id(job_id, attempt),
        job_timeout=settings.job_timeout_s,
        result_ttl=600,  # the outcome lives in our record; RQ's copy is only for `rq info`
        failure_ttl=settings.failure_ttl_s,
        description=f"reconstruct {job_id} (attempt {attempt})",
        pipeline=pipeline,
    )


def queue_length(conn: redis.Redis, settings: Settings) -> int:
    with conn.pipeline() as pipe:
        for m in settings.models:
            pipe.llen(f"rq:queue:{queue_name(settings, m)}")
        return int(sum(pipe.execute()))


def cancel_queued_rq(conn: redis.Redis, settings: Settings, rec: JobRecord) -> None:
    """Take a canceled job's RQ entry off the queue (best effort: a worker skips it anyway)."""
    try:
        job = Job.fetch(rq_job_id(rec.id, rec.attempts + 1), connection=conn, serializer=JSONSerializer)
        job.cancel()
        job.delete()
    except NoSuchJobError:
        pass
    except Exception:
        logger.warning("could not remove RQ job of %s", rec.id, exc_info=True)


def _redis_uptime_s(store: JobStore) -> float:
    try:
        return float(store.r.info("server").get("uptime_in_seconds", 1e9))
    except (redis.RedisError, ValueError):
        return 0.0


def abandon_if_dead(store: JobStore, rq_conn: redis.Redis, settings: Settings, rec: JobRecord) -> JobRecord:
    """If `rec` is running on a worker whose heartbeat is gone, re-queue or fail it now."""
    if rec.status != "running":
        return rec
    if rec.worker and store.worker_alive(rec.worker):
        current = store.r.hget(store.worker_key(rec.worker), "current_job")
        recent = rec.started_at is not None and time.time() - rec.started_at < 3 * settings.worker_heartbeat_s
        if current == rec.id or recent or current is None:
            return rec
        # the worker is alive but no longer running this job (it lost it): treat the job as abandoned
    if rec.started_at and time.time() - rec.started_at < 1.0:
        return rec  # the start and the heartbeat are written back to back
    if _redis_uptime_s(store) < 2 * settings.worker_ttl_s:
        # Redis restarted recently: heartbeat keys may have expired while it was down; give live workers
        # time to write theirs again before calling anyone dead
        return rec
    now = time.time()
    if rec.attempts <= settings.abandoned_retries:
        prev = store.transition(
            rec.id, "queued", ("running",), stage="queued", fraction=0.0, worker="", requeued_at=now
        )
        if prev:
            store.r.srem(store.running_key, rec.id)
            enqueue(rq_conn, settings, rec.id, rec.model, rec.attempts + 1)
            logger.warning(
                "job %s: worker %s died; re-queued (attempt %d)", rec.id, rec.worker, rec.attempts + 1
            )
    else:
        err = problem_body(
            "worker-lost",
            f"the worker running this job stopped during stage {rec.stage!r}",
            instance=f"/v1/jobs/{rec.id}",
        )
        prev = store.transition(rec.id, "failed", ("running",), error=err, finished_at=now)
        if prev:
            store.r.srem(store.running_key, rec.id)
            store.set_ttl(rec.id, settings.result_ttl_s)
            JobMetricsWriter(store.r, settings.queue_prefix).record("failed", None, "worker-lost")
            logger.warning("job %s: worker %s died; marked failed", rec.id, rec.worker)
    return store.get(rec.id) or rec


def reap_abandoned(store: JobStore, rq_conn: redis.Redis, settings: Settings) -> int:
    """One pass over running jobs (under a lock, so only one process does it at a time)."""
    lock = f"{settings.queue_prefix}:lock:reaper"
    if not store.r.set(lock, "1", nx=True, px=int(max(settings.reaper_interval_s, 0.5) * 1000)):
        return 0
    n = 0
    for job_id in store.queue_ids_running():
        rec = store.get(job_id)
        if rec is None or rec.status != "running":
            store.r.srem(store.running_key, job_id)
            continue
        after = abandon_if_dead(store, rq_conn, settings, rec)
        n += after.status != "running"
    return n


def clean_expired(store: JobStore, results: ResultStore, now: float | None = None) -> int:
    """Remove the folders of jobs whose record expired (or whose expiry time passed and which finished)."""
    now = time.time() if now is None else now
    n = 0
    for job_id in store.r.zrangebyscore(store.expiry_key, "-inf", now, start=0, num=500):
        rec = store.get(job_id)
        if rec is not None and rec.status not in FINISHED:
            continue  # a long-queued job: keep its inputs
        results.remove(job_id)
        store.r.zrem(store.expiry_key, job_id)
        n += 1
    if n:
        logger.info("cleaner: removed %d expired job folders", n)
    return n


class Housekeeper:
    """A daemon thread running the reaper (and optionally the cleaner) periodically."""

    def __init__(self, settings: Settings, results: ResultStore, clean: bool = True):
        self.settings = settings
        self.results = results
        self.clean = clean
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="plana3r-housekeeper", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()

    def _loop(self) -> None:
        text, raw = connect(self.settings.redis_url)
        store = JobStore(text, self.settings.queue_prefix)
        last_clean = 0.0
        while not self._stop.wait(self.settings.reaper_interval_s):
            try:
                reap_abandoned(store, raw, self.settings)
                if self.clean and time.time() - last_clean > self.settings.cleaner_interval_s:
                    lock = f"{self.settings.queue_prefix}:lock:cleaner"
                    if text.set(lock, "1", nx=True, ex=int(self.settings.cleaner_interval_s)):
                        clean_expired(store, self.results)
                    last_clean = time.time()
            except redis.RedisError as exc:
                logger.debug("housekeeper: Redis unavailable (%s)", exc)
            except Exception:
                logger.exception("housekeeper pass failed")
