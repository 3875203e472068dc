"""Job lifecycle operations shared by the API and the workers: connect, queue (atomically with the queue
length check), cancel, and remove expired artifacts.

RQ carries only `(job_id, attempt)` to a worker, with the JSON serializer and explicit job_timeout,
result_ttl and failure_ttl. Our own record (`jobs.store`) is the source of truth. Recovery of jobs whose
worker died runs on the worker side (`worker.reaper`); nothing here is called from an API read.
"""

from __future__ import annotations

import logging
import time

import redis
from rq import Queue
from rq.exceptions import NoSuchJobError
from rq.job import Job
from rq.serializers import JSONSerializer

from jobs.results import ResultStore
from jobs.settings import Settings
from jobs.store import FINISHED, JobRecord, JobStore

logger = logging.getLogger(__name__)

TASK = "worker.tasks.run_job"
"""The RQ job function (the contract between the queue and the worker; RQ imports it by name)."""

_SUBMIT_TRIES = 50


class QueueFullError(Exception):
    """The queues hold `max_queue_length` jobs or more: nothing was written."""


class QueueBusyError(Exception):
    """The queue length kept changing under a submission (extreme contention): nothing was written."""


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


def queue_depths(conn: redis.Redis, settings: Settings) -> dict[str, int]:
    """Jobs waiting per queue (one queue per accepted model)."""
    queues = [get_queue(conn, settings, m) for m in settings.models]
    with conn.pipeline(transaction=False) as pipe:
        for q in queues:
            pipe.llen(q.key)
        return {q.name: int(n) for q, n in zip(queues, pipe.execute(), strict=True)}


def submit(store: JobStore, raw: redis.Redis, settings: Settings, rec: JobRecord) -> None:
    """Record a new job and queue its first attempt in one transaction, if the queues have room.

    The queue length check and the writes are one optimistic transaction (WATCH the queues, read their
    lengths, MULTI, record + enqueue, EXEC; retried when a queue changed meanwhile), so concurrent
    submissions can never queue more than `max_queue_length` jobs. Raises QueueFullError / QueueBusyError
    with nothing written."""
    keys = [get_queue(raw, settings, m).key for m in settings.models]
    for _ in range(_SUBMIT_TRIES):
        with raw.pipeline() as pipe:
            try:
                pipe.watch(*keys)
                waiting = sum(int(pipe.llen(k)) for k in keys)
                if waiting >= settings.max_queue_length:
                    raise QueueFullError(waiting)
                pipe.multi()
                enqueue(raw, settings, rec.id, rec.model, attempt=1, pipeline=pipe)
                store.create(rec, settings.result_ttl_s + settings.job_timeout_s, pipe)
                pipe.execute()
                return
            except redis.WatchError:
                continue
    raise QueueBusyError(rec.id)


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


def clean_expired(store: JobStore, results: ResultStore, now: float | None = None) -> int:
    """Remove the folders of jobs whose record expired (or whose expiry time passed and which finished)."""
    now = time.time() if now is None else now
    n = 0
    for job_id in store.expired_ids(now):
        rec = store.get(job_id)
        if rec is not None and rec.status not in FINISHED:
            continue  # a long-queued job: keep its inputs
        results.remove(job_id)
        store.forget_expiry(job_id)
        n += 1
    if n:
        logger.info("cleaner: removed %d expired job folders", n)
    return n
