"""`plana3r worker`: one RQ worker process (one per GPU, or a few on a CPU host).

Start-up, in this order, before any job is taken: load the backend (the native extension is built/loaded
and checked, the model is loaded onto its device) -- any failure exits with status 3 and a clear message;
register a heartbeat in Redis saying the extension is loaded (what /readyz looks for); then run an RQ
`SimpleWorker` (jobs run in this process, no fork after the model is loaded) with the JSON serializer on the
model's queue. A housekeeping thread re-queues or fails jobs of dead workers and removes expired artifacts.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import time
from pathlib import Path

logger = logging.getLogger(__name__)


def configure(parser: argparse.ArgumentParser) -> None:
    from plana3r_core.model.configs import PRECISIONS  # torch-free

    parser.add_argument("--model", default=None, help="model to load (default PLANA3R_MODEL or tiny)")
    parser.add_argument("--checkpoint", type=Path, default=None, help="checkpoint file (non-embedded models)")
    parser.add_argument("--device", default=None, help="auto, cpu, cuda, cuda:N (default PLANA3R_DEVICE)")
    parser.add_argument(
        "--precision",
        default=None,
        choices=PRECISIONS,
        help="network precision (default PLANA3R_PRECISION or fp32)",
    )
    parser.add_argument("--redis-url", default=None, help="default PLANA3R_REDIS_URL")
    parser.add_argument("--data-dir", type=Path, default=None, help="result store (default PLANA3R_DATA_DIR)")
    parser.add_argument("--name", default=None, help="worker name (default host.pid.random)")
    parser.add_argument("--burst", action="store_true", help="exit when the queue is empty")
    parser.add_argument("--max-jobs", type=int, default=None, help="exit after this many jobs (recycling)")


def _worker_class():
    from rq import SimpleWorker

    class ModelWorker(SimpleWorker):
        """RQ's in-process worker: the job runs where the model was loaded (no fork, CUDA-safe).

        Changes: the command-channel thread polls every second instead of every 60 s (redis-py joins that
        thread at shutdown, which would otherwise hold a warm shutdown for up to a minute); a Redis outage
        during RQ's own bookkeeping around a job is waited out instead of ending the worker (the job's
        outcome is already in our record, written with retries by worker.tasks); and a stop request is
        remembered so that the command can tell a requested stop from a crash.
        """

        stop_was_requested = False

        def request_stop(self, signum, frame) -> None:
            self.stop_was_requested = True
            super().request_stop(signum, frame)

        def execute_job(self, job, queue) -> None:
            import redis

            try:
                super().execute_job(job, queue)
            except (redis.ConnectionError, redis.TimeoutError) as exc:
                self.log.warning(
                    "Worker %s: Redis unavailable around job %s (%s); waiting for it",
                    self.name,
                    job.id,
                    type(exc).__name__,
                )
                delay = 0.5
                while True:
                    try:
                        self.connection.ping()
                        break
                    except (redis.ConnectionError, redis.TimeoutError):
                        time.sleep(delay)
                        delay = min(delay * 2, 5.0)
                self.log.info("Worker %s: Redis is back", self.name)

        def subscribe(self) -> None:
            self.log.info("Worker %s: subscribing to channel %s", self.name, self.pubsub_channel_name)
            self.pubsub = self.connection.pubsub()
            self.pubsub.subscribe(**{self.pubsub_channel_name: self.handle_payload})
            self.pubsub_thread = self.pubsub.run_in_thread(
                sleep_time=1.0, daemon=True, exception_handler=self._pubsub_exception_handler
            )

    return ModelWorker


def run(args: argparse.Namespace) -> int:
    """settings -> backend start (exit 3) -> Redis (exit 4) -> runtime + heartbeat + housekeeper -> work."""
    from jobs import lifecycle
    from jobs.settings import get_settings
    from worker import runtime
    from worker.backends import load_backend
    from worker.reaper import Housekeeper

    settings = _settings_from(args, get_settings)
    try:
        backend = load_backend(settings.pipeline)
        # precision is passed only when it is not the default, so that a custom backend (PLANA3R_PIPELINE=
        # module:Class) written for start(model, checkpoint, device) keeps working
        extra = {} if settings.precision == "fp32" else {"precision": settings.precision}
        info = backend.start(settings.model, settings.checkpoint, settings.device, **extra)
    except Exception as exc:
        logger.exception("worker start-up failed")
        print(f"plana3r worker: cannot start: {type(exc).__name__}: {exc}", file=sys.stderr)  # noqa: T201
        return 3
    text, raw = lifecycle.connect(settings.redis_url)
    try:
        text.ping()
    except Exception as exc:
        print(f"plana3r worker: Redis at {settings.redis_url} unreachable: {exc}", file=sys.stderr)  # noqa: T201
        return 4
    rt = _runtime(args, settings, backend, info, text, raw)
    runtime.install(rt)
    heartbeat = runtime.Heartbeat(rt)
    heartbeat.start()
    keeper = Housekeeper(settings, rt.results)
    keeper.start()
    try:
        worker, worked = _work(args, rt)
    finally:
        keeper.stop()
        heartbeat.stop()
    if args.burst or worker.stop_was_requested or (args.max_jobs and worked):
        return 0
    logger.error("worker %s stopped without being asked to (see the log above)", rt.name)
    return 1  # a crash: let the supervisor (serve, compose, systemd) restart it


def _settings_from(args: argparse.Namespace, get_settings):
    """Command-line flags override their PLANA3R_* variables."""
    for flag, env in (
        ("model", "PLANA3R_MODEL"),
        ("device", "PLANA3R_DEVICE"),
        ("precision", "PLANA3R_PRECISION"),
        ("redis_url", "PLANA3R_REDIS_URL"),
        ("data_dir", "PLANA3R_DATA_DIR"),
        ("checkpoint", "PLANA3R_CHECKPOINT"),
    ):
        value = getattr(args, flag)
        if value is not None:
            os.environ[env] = str(value)
    get_settings.cache_clear()
    return get_settings()


def _runtime(args, settings, backend, info, text, raw):
    """The process-wide state jobs run with, and the facts the heartbeat publishes."""
    from jobs import lifecycle
    from jobs.metrics import JobMetricsWriter
    from jobs.results import ResultStore
    from jobs.store import JobStore
    from worker import runtime

    results = ResultStore(settings.data_dir)
    results.ensure()
    name = args.name or runtime.worker_name()
    return runtime.Runtime(
        settings=settings,
        backend=backend,
        text=text,
        raw=raw,
        store=JobStore(text, settings.queue_prefix),
        results=results,
        metrics=JobMetricsWriter(text, settings.queue_prefix),
        name=name,
        info={
            "name": name,
            "pid": os.getpid(),
            "model": settings.model,
            "backend": backend.name,
            "ready": True,  # backend.start() succeeded: this worker can run jobs
            "ext_loaded": bool(info.get("ext_loaded", False)),
            "ext": info.get("ext", ""),
            "device": info.get("device", ""),
            "precision": info.get("precision", ""),
            "render_check": info.get("render_check", ""),
            "started_at": time.time(),
            "queue": lifecycle.queue_name(settings, settings.model),
        },
    )


def _work(args: argparse.Namespace, rt):
    """Run the RQ worker on the model's queue until it stops; returns (worker, whether it worked)."""
    from rq.serializers import JSONSerializer

    from jobs import lifecycle

    queue = lifecycle.get_queue(rt.raw, rt.settings, rt.settings.model)
    ModelWorker = _worker_class()
    worker = ModelWorker(
        [queue],
        connection=rt.raw,
        serializer=JSONSerializer,
        name=rt.name,
        worker_ttl=max(60, int(rt.settings.worker_ttl_s) * 6),
    )
    logger.info(
        "worker %s: model %s (%s) on %s, queue %s",
        rt.name,
        rt.settings.model,
        rt.backend.name,
        rt.info.get("device"),
        queue.name,
    )
    worked = worker.work(burst=args.burst, max_jobs=args.max_jobs, logging_level=args.log_level.upper())
    return worker, worked
