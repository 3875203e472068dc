"""Liveness, readiness and Prometheus metrics (no API key needed)."""

from __future__ import annotations

from collections import Counter

import redis
from fastapi import APIRouter, Request, Response
from fastapi.responses import JSONResponse
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest

from service.deps import get_state
from service.schemas import Health, Ready

router = APIRouter(tags=["health"])


@router.get("/healthz", response_model=Health, summary="Liveness")
async def healthz() -> Health:
    """The API process is up (says nothing about Redis or workers)."""
    # async: no I/O, so no thread-pool hop (a plain `def` route runs in the thread pool)
    return Health()


@router.get(
    "/readyz",
    response_model=Ready,
    summary="Readiness",
    responses={503: {"model": Ready, "description": "Redis unreachable or no worker ready"}},
)
def readyz(request: Request) -> JSONResponse:
    """Ready = Redis reachable and at least one live worker ready to run jobs (for the real backend: the
    model and the native extension loaded and self-checked).

    `backends` counts ready workers by backend (`real`, `simulated`): a deployment running the simulated
    stand-in is visible here, and `ext_loaded` says how many of them loaded the native extension.

    `models` breaks the workers down by the model they serve (one queue per model), so a deployment that
    accepts several models can see which of them has no worker."""
    state = get_state(request)
    served = state.settings.models
    try:
        state.text.ping()
        live = state.store.live_workers()
    except redis.RedisError as exc:
        body = Ready(
            ready=False,
            redis=False,
            workers=0,
            models=dict.fromkeys(served, 0),
            detail=f"Redis unreachable ({type(exc).__name__})",
        )
        return JSONResponse(body.model_dump(), status_code=503)
    workers = [w for w in live if w.get("ready") == "1"]
    per_model = Counter(w.get("model", "") for w in workers)
    backends = Counter(w.get("backend", "") or "unknown" for w in workers)
    precisions = Counter(w.get("precision", "") or "unknown" for w in workers)
    ok = bool(workers)
    idle = [m for m in served if per_model[m] == 0]
    degraded = state.store.degraded()
    if not ok:
        detail = degraded or "no live worker ready (model and extension loaded)"
    elif idle:
        detail = "no live worker for model " + ", ".join(idle)
    else:
        detail = None
    body = Ready(
        ready=ok,
        redis=True,
        workers=len(workers),
        models={m: per_model[m] for m in served},
        backends=dict(sorted(backends.items())),
        ext_loaded=sum(w.get("ext_loaded") == "1" for w in workers),
        precisions=dict(sorted(precisions.items())),
        detail=detail,
    )
    return JSONResponse(body.model_dump(), status_code=200 if ok else 503)


@router.get(
    "/metrics",
    summary="Prometheus metrics",
    responses={200: {"content": {"text/plain": {}}, "description": "Prometheus text format"}},
)
def metrics(request: Request) -> Response:
    """Requests, latencies, queue depth, live workers, job durations by stage, failures by type."""
    state = get_state(request)
    return (
        Response(
            generate_latest(request.app.state.registry),
            media_type=CONTENT_TYPE_LATEST,
            headers={"Cache-Control": "no-store"},
        )
        if state
        else Response(status_code=503)
    )
