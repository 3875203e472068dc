"""The RQ job function: `run_job(job_id, attempt)` (JSON-serializable arguments only).

It claims the job (queued -> running, compare-and-set), loads the inputs from the result store, runs the
backend with a progress callback that writes `stage`/`fraction` into the job record and checks the cancel
flag (cooperative cancel: the callback raises between stages), writes the artifacts into a temp folder that
is renamed into place, and only then marks the job succeeded. Any exception marks it failed with a problem
body; the traceback goes to the worker log (and RQ's failed registry), never to the client.
"""

from __future__ import annotations

import logging
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import redis
from rq.timeouts import JobTimeoutException

from jobs.manifest import JOB_STAGES, predicts_fov
from jobs.problems import problem_body
from plana3r_core.inputs.intrinsics import Intrinsics
from plana3r_core.inputs.photo import load_photo, photo_intrinsics
from plana3r_core.inputs.resolution import bound_view
from plana3r_core.options import ReconstructOptions
from worker import limits, runtime

logger = logging.getLogger(__name__)


class JobCanceledError(Exception):
    """Raised by the progress callback when the job's cancel flag is set."""


class ProgressReporter:
    """The `progress(stage, fraction=None)` callback handed to the pipeline."""

    def __init__(self, rt: runtime.Runtime, job_id: str):
        self.rt = rt
        self.job_id = job_id
        self.stage: str | None = None
        self.stage_started = time.perf_counter()
        self.timings_ms: dict[str, float] = {}
        self.overall = 0.0

    def __call__(self, stage: str, fraction: float | None = None, *args: Any, **kwargs: Any) -> None:
        now = time.perf_counter()
        if stage != self.stage:
            self._close_stage(now)
            self.stage = stage
        f = 0.0 if fraction is None else min(max(float(fraction), 0.0), 1.0)
        if stage in JOB_STAGES:
            self.overall = max(self.overall, (JOB_STAGES.index(stage) + f) / len(JOB_STAGES))
        try:
            canceled = self.rt.store.progress(self.job_id, stage, round(self.overall, 4))
        except redis.RedisError as exc:  # Redis restarting: progress is best effort, the job goes on
            logger.warning("job %s: progress not recorded (%s)", self.job_id, type(exc).__name__)
            canceled = False
        if canceled:
            raise JobCanceledError

    def _close_stage(self, now: float) -> None:
        if self.stage is not None:
            ms = (now - self.stage_started) * 1000.0
            self.timings_ms[self.stage] = self.timings_ms.get(self.stage, 0.0) + ms
        self.stage_started = now

    def finish(self) -> dict[str, float]:
        self._close_stage(time.perf_counter())
        self.stage = None
        return {k: round(v, 2) for k, v in self.timings_ms.items()}


def _durable(fn: Callable[[], Any], what: str, give_up_s: float = 600.0) -> Any:
    """Run a Redis write that must not be lost, retrying through a Redis outage (restart, fail-over)."""
    delay, deadline = 0.25, time.monotonic() + give_up_s
    while True:
        try:
            return fn()
        except (redis.ConnectionError, redis.TimeoutError) as exc:
            if time.monotonic() > deadline:
                raise
            logger.warning("%s: Redis unavailable (%s); retrying in %.1f s", what, type(exc).__name__, delay)
            time.sleep(delay)
            delay = min(delay * 2, 5.0)


@dataclass
class JobInputs:
    images: list[np.ndarray]
    intrinsics: list[np.ndarray | None]  # None: the FoV model's prediction
    options: ReconstructOptions
    intrinsics_source: list[str]  # per view (plana3r_core.inputs.photo.SOURCES)


class InputsMissingError(Exception):
    """The job's uploaded inputs are no longer in the result store."""


def run_job(job_id: str, attempt: int = 1) -> dict[str, Any]:
    """Claim -> load inputs -> reconstruct -> write and publish artifacts -> mark succeeded (or failed)."""
    rt = runtime.current()
    if not _claim(rt, job_id, attempt):
        rec = rt.store.get(job_id)
        logger.info("job %s: not started (status %s)", job_id, rec.status if rec else "gone")
        return {"skipped": rec.status if rec else "gone"}
    reporter = ProgressReporter(rt, job_id)
    try:
        inputs = _load_inputs(rt, job_id)
        logger.info(
            "job %s: %d images, model %s (attempt %d)",
            job_id,
            len(inputs.images),
            inputs.options.model,
            attempt,
        )
        compute_ms, pipeline_timings = _reconstruct_and_publish(rt, job_id, inputs, reporter)
        return _mark_succeeded(rt, job_id, reporter, compute_ms, pipeline_timings)
    except InputsMissingError:
        return _fail(rt, job_id, "inputs-missing", "the job's uploaded inputs are no longer in the store")
    except JobCanceledError:
        return _mark_canceled(rt, job_id, reporter)
    except JobTimeoutException:
        logger.error("job %s timed out after %d s", job_id, rt.settings.job_timeout_s)
        detail = f"the reconstruction took longer than {rt.settings.job_timeout_s} s"
        _fail(rt, job_id, "job-timeout", detail, reporter)
        raise
    except Exception as exc:
        if limits.is_out_of_memory(exc):
            logger.error("job %s: over its memory limit in stage %s (%s)", job_id, reporter.stage, exc)
            _fail(rt, job_id, "job-memory", _memory_message(rt, reporter.stage), reporter)
        else:
            logger.exception("job %s failed in stage %s", job_id, reporter.stage)
            _fail(rt, job_id, "job-failed", _public_message(exc, reporter.stage), reporter)
        raise
    finally:
        _release(rt, job_id)


def _claim(rt: runtime.Runtime, job_id: str, attempt: int) -> bool:
    """queued -> running (compare-and-set), then say so in the running set and the heartbeat."""
    store, started = rt.store, time.time()
    prev = _durable(
        lambda: store.transition(
            job_id,
            "running",
            ("queued",),
            started_at=started,
            worker=rt.name,
            attempts=attempt,
            stage="preprocess",
            fraction=0.0,
        ),
        f"job {job_id}: start",
    )
    if prev is None:
        return False
    _durable(lambda: store.mark_running(job_id), f"job {job_id}: start")
    rt.current_job = job_id
    _durable(lambda: store.set_current_job(rt.name, job_id), f"job {job_id}: start")
    return True


def _load_inputs(rt: runtime.Runtime, job_id: str) -> JobInputs:
    try:
        paths, request = rt.results.read_inputs(job_id)
    except FileNotFoundError:
        raise InputsMissingError(job_id) from None
    options = ReconstructOptions.model_validate(request["options"])
    given = request.get("intrinsics") or [None] * len(paths)  # as the API checked them: {fx, fy, cx, cy}
    fov = predicts_fov(options.model)
    # one image decoded at a time (EXIF orientation applied, its EXIF K read), scaled down to the output
    # bound at once (K with it); a view without given K takes it from EXIF, the network or the prior
    images, Ks, sources = [], [], []
    for i, (p, k) in enumerate(zip(paths, given, strict=True)):
        photo = load_photo(p.read_bytes())
        K, source = photo_intrinsics(photo, None if k is None else Intrinsics.from_mapping(k, i), fov)
        image, K = bound_view(photo.pixels, K, rt.settings.max_output_side)
        images.append(image)
        Ks.append(K)
        sources.append(source)
    return JobInputs(images, Ks, options, sources)


def _reconstruct_and_publish(
    rt: runtime.Runtime, job_id: str, inputs: JobInputs, reporter: ProgressReporter
) -> tuple[float, dict[str, Any] | None]:
    """Run the backend under the job's memory limit and publish its artifacts (temp folder, then one
    rename). Returns (compute ms, the pipeline's own timings); compute_ms = time inside the backend, the
    rest is service overhead."""
    tmp: Path | None = None
    cpu = rt.info.get("device", "cpu") == "cpu"
    budget = rt.settings.job_memory_mb * 1024 * 1024 if cpu else 0
    try:
        t0 = time.perf_counter()
        with limits.job_memory_limit(budget):
            recon = rt.backend.reconstruct(
                inputs.images,
                inputs.intrinsics,
                inputs.options,
                reporter,
                intrinsics_source=inputs.intrinsics_source,
            )
            reporter("export", 0.0)
            tmp = rt.results.new_artifacts_tmp(job_id)
            rt.backend.write_artifacts(recon, tmp, inputs.options)
        compute_ms = (time.perf_counter() - t0) * 1000.0
        reporter("export", 1.0)  # last cancel check before publishing
        rt.results.publish(job_id, tmp)
        tmp = None
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    extra = getattr(recon, "timings_ms", None)
    return compute_ms, extra if isinstance(extra, dict) else None


def _mark_succeeded(
    rt: runtime.Runtime,
    job_id: str,
    reporter: ProgressReporter,
    compute_ms: float,
    pipeline_timings: dict[str, Any] | None,
) -> dict[str, Any]:
    timings = reporter.finish()
    timings.update({f"pipeline.{k}": round(float(v), 2) for k, v in (pipeline_timings or {}).items()})
    finished = time.time()
    ok = _durable(
        lambda: rt.store.transition(
            job_id,
            "succeeded",
            ("running",),
            finished_at=finished,
            stage="done",
            fraction=1.0,
            compute_ms=round(compute_ms, 2),
            timings_ms=timings,
        ),
        f"job {job_id}: success",
    )
    if not ok:
        logger.warning("job %s finished but was no longer running (reaped?)", job_id)
    rt.metrics.record("succeeded", timings, None)
    logger.info("job %s succeeded in %.0f ms", job_id, compute_ms)
    return {"status": "succeeded", "compute_ms": compute_ms}


def _mark_canceled(rt: runtime.Runtime, job_id: str, reporter: ProgressReporter) -> dict[str, Any]:
    finished = time.time()
    _durable(
        lambda: rt.store.transition(job_id, "canceled", ("running",), finished_at=finished, stage="canceled"),
        f"job {job_id}: cancel",
    )
    rt.metrics.record("canceled", reporter.finish(), None)
    logger.info("job %s canceled during %s", job_id, reporter.stage)
    return {"status": "canceled"}


def _release(rt: runtime.Runtime, job_id: str) -> None:
    """Whatever the outcome: out of the running set, the record's TTL set, the worker free again."""
    _durable(lambda: rt.store.clear_running(job_id), f"job {job_id}: clean-up")
    _durable(lambda: rt.store.set_ttl(job_id, rt.settings.result_ttl_s), f"job {job_id}: clean-up")
    rt.current_job = ""
    rt.jobs_done += 1


def _fail(
    rt: runtime.Runtime, job_id: str, slug: str, detail: str, reporter: ProgressReporter | None = None
) -> dict[str, Any]:
    stage = reporter.stage if reporter else None
    err = problem_body(slug, detail, instance=f"/v1/jobs/{job_id}", stage=stage)
    finished = time.time()
    _durable(
        lambda: rt.store.transition(job_id, "failed", ("running",), finished_at=finished, error=err),
        f"job {job_id}: failure",
    )
    rt.metrics.record("failed", reporter.finish() if reporter else None, slug)
    return {"status": "failed", "type": slug}


def _memory_message(rt: runtime.Runtime, stage: str | None) -> str:
    where = f" during {stage}" if stage else ""
    return (
        f"the reconstruction needed more than the {rt.settings.job_memory_mb} MiB a job may use on this "
        f"worker{where}; send fewer or smaller images"
    )


def _public_message(exc: Exception, stage: str | None) -> str:
    """What the client may see: the error class and a short message without paths."""
    msg = str(exc).splitlines()[0] if str(exc) else ""
    if isinstance(exc, OSError) and exc.strerror:  # "Read-only file system", "No space left on device"
        msg = f"[Errno {exc.errno}] {exc.strerror}"  # without the file name (a server path)
    if "/" in msg or "\\" in msg:
        msg = ""
    msg = msg[:200]
    where = f" during {stage}" if stage else ""
    return f"{type(exc).__name__}{where}" + (f": {msg}" if msg else "")
