"""The process-wide state of a worker: the loaded backend and the stores, set once by `plana3r worker`
before the first job, read by the job function (the worker runs jobs in its own process: no fork)."""

from __future__ import annotations

import contextlib
import logging
import os
import socket
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import redis

from jobs.metrics import JobMetricsWriter
from jobs.results import ResultStore
from jobs.settings import Settings
from jobs.store import JobStore
from worker.backends import Backend

logger = logging.getLogger(__name__)


@dataclass
class Runtime:
    settings: Settings
    backend: Backend
    text: redis.Redis
    raw: redis.Redis
    store: JobStore
    results: ResultStore
    metrics: JobMetricsWriter
    name: str
    info: dict[str, Any] = field(default_factory=dict)
    current_job: str = ""
    jobs_done: int = 0


_current: Runtime | None = None


def install(rt: Runtime) -> None:
    global _current
    _current = rt


def current() -> Runtime:
    if _current is None:
        raise RuntimeError("no worker runtime: run jobs with `plana3r worker` (it loads the model first)")
    return _current


def worker_name() -> str:
    return f"{socket.gethostname()}.{os.getpid()}.{os.urandom(3).hex()}"


class Heartbeat:
    """Refresh the worker's key in Redis every `worker_heartbeat_s`, from a thread, also during a job (the
    RQ SimpleWorker itself sends no heartbeat while a job runs)."""

    def __init__(self, rt: Runtime):
        self.rt = rt
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="plana3r-heartbeat", daemon=True)

    def beat(self) -> None:
        rt = self.rt
        info = dict(rt.info)
        info.update(current_job=rt.current_job, jobs_done=rt.jobs_done, seen_at=time.time())
        rt.store.heartbeat(rt.name, info, rt.settings.worker_ttl_s)
        if rt.settings.worker_alive_file:  # the image's HEALTHCHECK: alive = a recent beat reached Redis
            Path(rt.settings.worker_alive_file).touch()

    def start(self) -> None:
        self.beat()
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        with contextlib.suppress(redis.RedisError):
            self.rt.store.worker_gone(self.rt.name)

    def _loop(self) -> None:
        while not self._stop.wait(self.rt.settings.worker_heartbeat_s):
            try:
                self.beat()
            except redis.RedisError:  # Redis restarting: the next beat re-creates the key
                pass
            except Exception:  # e.g. a MemoryError while a job is at its memory cap: beat again next time
                logger.warning("heartbeat failed", exc_info=True)
