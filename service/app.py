"""The FastAPI app factory.

    uvicorn --factory service.app:create_app      (settings from PLANA3R_* variables)

The API process never loads the model: it validates uploads, writes them to the result store, records and
queues jobs, and serves status and artifacts. It is stateless (everything is in Redis and the result
store), so any number of replicas can run behind a load balancer.
"""

from __future__ import annotations

import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path

from anyio import CapacityLimiter
from fastapi import FastAPI, Request
from fastapi.responses import FileResponse, JSONResponse, Response
from fastapi.staticfiles import StaticFiles
from prometheus_client import CollectorRegistry

from jobs import lifecycle
from jobs.metrics import JobMetricsReader
from jobs.results import ResultStore
from jobs.settings import Settings, get_settings
from jobs.store import JobStore
from service.deps import AppState
from service.limits import BodyLimitMiddleware, BodyTooLargeError, MetricsMiddleware
from service.metrics import RedisJobCollector, RequestMetrics, scrape_registry
from service.problems import install_handlers, problem_response
from service.routes_health import router as health_router
from service.routes_jobs import router as jobs_router

logger = logging.getLogger(__name__)

STATIC_DIR = Path(__file__).resolve().parent / "static"

DESCRIPTION = """Metric planar 3D reconstruction of indoor scenes from 2-16 photos.

Submit images and intrinsics with `POST /v1/jobs` (multipart), poll `GET /v1/jobs/{id}` until the status is
`succeeded`, then download `result`, `scene.glb`, `primitives.ply` and per-view PNGs. Every error is
`application/problem+json` with a stable `type`. Routes under `/v1` need `Authorization: Bearer <key>`
unless the server runs with auth off on loopback.
"""


def create_app(settings: Settings | None = None) -> FastAPI:
    """settings -> state (Redis, stores, metrics) -> app with handlers, routes, the page and middleware."""
    settings = settings or get_settings()
    settings.check_auth_binding()
    state, scrape = _state(settings)
    app = FastAPI(
        title="Plana3R",
        version="1.0.0",
        description=DESCRIPTION,
        lifespan=_lifespan(state),
        openapi_url="/openapi.json",
        docs_url="/docs",
        redoc_url=None,
    )
    app.state.plana3r = state
    app.state.registry = scrape
    install_handlers(app)

    @app.exception_handler(BodyTooLargeError)
    def _too_large(request: Request, exc: BodyTooLargeError) -> JSONResponse:
        return problem_response("payload-too-large", str(exc), request.url.path)

    app.include_router(jobs_router)
    app.include_router(health_router)

    @app.get("/", include_in_schema=False)
    def index() -> Response:
        page = STATIC_DIR / "index.html"
        if page.is_file():
            return FileResponse(page, media_type="text/html", headers={"Cache-Control": "no-cache"})
        return JSONResponse({"service": "plana3r", "docs": "/docs", "openapi": "/openapi.json"})

    app.mount("/static", StaticFiles(directory=STATIC_DIR, check_dir=False), name="static")
    app.add_middleware(BodyLimitMiddleware, limit=settings.max_request_bytes)
    app.add_middleware(MetricsMiddleware, metrics=state.metrics)
    return app


def _state(settings: Settings) -> tuple[AppState, CollectorRegistry]:
    """The app's shared state and the registry /metrics exposes."""
    text, raw = lifecycle.connect(settings.redis_url)
    results = ResultStore(settings.data_dir, fsync=settings.fsync_uploads)
    results.ensure()
    registry = CollectorRegistry()
    store = JobStore(text, settings.queue_prefix)
    state = AppState(
        settings=settings,
        text=text,
        raw=raw,
        store=store,
        results=results,
        metrics=RequestMetrics(registry),
        key_hashes=settings.key_hashes,
        submit_limiter=CapacityLimiter(settings.submit_threads),
    )
    scrape = scrape_registry(registry)
    scrape.register(
        RedisJobCollector(
            JobMetricsReader(text, settings.queue_prefix),
            lambda: lifecycle.queue_depths(text, settings),
            lambda: len(store.live_workers()),
            lambda: (store.restarts(), store.degraded() is not None),
        )
    )
    return state, scrape


def _lifespan(state: AppState):
    settings = state.settings

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        # no background writers here: recovery of abandoned jobs and the cleaner run in the workers
        logger.info(
            "API ready: redis %s, data dir %s, auth %s",
            _redact(settings.redis_url),
            settings.data_dir,
            "on" if settings.auth_enabled else "OFF (loopback)",
        )
        try:
            yield
        finally:
            state.text.close()
            state.raw.close()

    return lifespan


def _redact(url: str) -> str:
    """Hide a password in a Redis URL before logging it."""
    if "@" not in url:
        return url
    scheme, _, rest = url.partition("://")
    return f"{scheme}://***@{rest.split('@', 1)[1]}"
