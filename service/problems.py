"""The FastAPI side of RFC 9457 problem details: `ProblemError` and the handlers that turn every error into
problem+json. The kinds themselves (one stable `type` per error) are in `jobs.problems`."""

from __future__ import annotations

import json
import logging
from typing import Any

import redis
from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.requests import ClientDisconnect

from jobs.problems import KINDS, PROBLEM_MEDIA_TYPE, problem_body

logger = logging.getLogger(__name__)

CLIENT_CLOSED_REQUEST = 499

_BY_STATUS = {
    408: "request-timeout",
    400: "bad-request",
    401: "unauthorized",
    404: "not-found",
    405: "method-not-allowed",
    413: "payload-too-large",
    415: "unsupported-media-type",
    422: "invalid-request",
    429: "rate-limited",
    503: "service-unavailable",
}


class ProblemError(Exception):
    """Raise anywhere in a request to answer with a problem+json body."""

    def __init__(self, slug: str, detail: str, *, headers: dict[str, str] | None = None, **extra: Any):
        super().__init__(detail)
        self.kind = KINDS[slug]
        self.detail = detail
        self.headers = headers or {}
        self.extra = extra


def problem_response(
    slug: str, detail: str, instance: str | None = None, headers: dict[str, str] | None = None, **extra: Any
) -> JSONResponse:
    body = problem_body(slug, detail, instance, **extra)
    return JSONResponse(body, status_code=body["status"], headers=headers, media_type=PROBLEM_MEDIA_TYPE)


def install_handlers(app: FastAPI) -> None:
    """Turn every error the app can raise into problem+json (and document the 422s as such)."""
    _document_validation_errors_as_problems(app)

    @app.exception_handler(ProblemError)
    def _problem(request: Request, exc: ProblemError) -> JSONResponse:
        return problem_response(exc.kind.slug, exc.detail, request.url.path, exc.headers, **exc.extra)

    @app.exception_handler(RequestValidationError)
    def _validation(request: Request, exc: RequestValidationError) -> JSONResponse:
        errors = [
            {"loc": [str(p) for p in e.get("loc", ())], "msg": str(e.get("msg", ""))} for e in exc.errors()
        ]
        detail = "; ".join(f"{'.'.join(e['loc'])}: {e['msg']}" for e in errors) or "invalid request"
        return problem_response("invalid-request", detail, request.url.path, errors=errors)

    @app.exception_handler(StarletteHTTPException)
    def _http(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        slug = _BY_STATUS.get(exc.status_code)
        if slug is None:
            body = {
                "type": "about:blank",
                "title": str(exc.detail),
                "status": exc.status_code,
                "detail": str(exc.detail),
                "instance": request.url.path,
            }
            return JSONResponse(
                body,
                status_code=exc.status_code,
                media_type=PROBLEM_MEDIA_TYPE,
                headers=getattr(exc, "headers", None),
            )
        return problem_response(slug, str(exc.detail), request.url.path, getattr(exc, "headers", None))

    @app.exception_handler(ClientDisconnect)
    def _client_gone(request: Request, exc: ClientDisconnect) -> Response:
        # the client closed the connection mid-request (e.g. an aborted upload): nobody reads an answer;
        # 499 ("client closed request", as nginx counts it) goes to the metrics, one line to the log
        logger.warning("client closed the connection during %s %s", request.method, request.url.path)
        return Response(status_code=CLIENT_CLOSED_REQUEST)

    @app.exception_handler(redis.ConnectionError)
    @app.exception_handler(redis.TimeoutError)
    def _redis_down(request: Request, exc: Exception) -> JSONResponse:
        # Redis unreachable, restarting or still loading its AOF: a transient outage, so 503 + Retry-After
        logger.warning("Redis unavailable on %s %s: %s", request.method, request.url.path, type(exc).__name__)
        return problem_response(
            "service-unavailable",
            "the job store is unavailable; retry shortly",
            request.url.path,
            {"Retry-After": "5"},
        )

    @app.exception_handler(Exception)
    def _unexpected(request: Request, exc: Exception) -> JSONResponse:
        logger.error("unhandled error on %s %s", request.method, request.url.path, exc_info=exc)
        return problem_response("internal-error", "an unexpected error occurred", request.url.path)


def _document_validation_errors_as_problems(app: FastAPI) -> None:
    """FastAPI documents its automatic 422 as JSON `HTTPValidationError`; ours is a problem+json body."""
    default_openapi = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is not None:
            return app.openapi_schema
        schema = default_openapi()
        for item in schema.get("paths", {}).values():
            for op in item.values():
                resp = op.get("responses", {}).get("422") if isinstance(op, dict) else None
                if resp is not None:
                    resp["content"] = {
                        PROBLEM_MEDIA_TYPE: {"schema": {"$ref": "#/components/schemas/Problem"}}
                    }
        comps = schema.get("components", {}).get("schemas", {})
        if "Problem" not in comps:  # every app here references it already; keep the document valid anyway
            from service.schemas import Problem

            comps["Problem"] = Problem.model_json_schema(ref_template="#/components/schemas/{model}")
        if "HTTPValidationError" not in json.dumps(schema.get("paths", {})):
            comps.pop("HTTPValidationError", None)
            comps.pop("ValidationError", None)
        return schema

    app.openapi = openapi  # type: ignore[method-assign]
