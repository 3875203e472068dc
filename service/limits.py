"""ASGI middleware: a whole-request body cap (counted while streaming) and request metrics."""

from __future__ import annotations

import time
from typing import Any

from starlette.types import ASGIApp, Message, Receive, Scope, Send

from service.metrics import RequestMetrics
from service.problems import problem_response


class BodyTooLargeError(Exception):
    """Raised from `receive` once a request body passes the cap; the route turns it into a 413."""


class BodyLimitMiddleware:
    """Reject bodies over `limit` bytes: at once from Content-Length, else while the body streams in,
    so an oversized upload is never read whole."""

    def __init__(self, app: ASGIApp, limit: int):
        self.app = app
        self.limit = limit

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope["method"] in ("GET", "HEAD", "OPTIONS"):
            await self.app(scope, receive, send)
            return
        for name, value in scope.get("headers", []):
            if name == b"content-length":
                try:
                    declared = int(value)
                except ValueError:
                    declared = -1
                if declared < 0:
                    resp = problem_response("bad-request", "invalid Content-Length", scope.get("path"))
                    await resp(scope, receive, send)
                    return
                if declared > self.limit:
                    resp = problem_response(
                        "payload-too-large",
                        f"the request body exceeds {self.limit} bytes",
                        scope.get("path"),
                        limit=self.limit,
                    )
                    await resp(scope, receive, send)
                    return
        seen = 0
        limit = self.limit

        async def limited_receive() -> Message:
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > limit:
                    raise BodyTooLargeError(f"the request body exceeds {limit} bytes")
            return message

        await self.app(scope, limited_receive, send)


class MetricsMiddleware:
    """Count requests and time them, labelled by route template (never by raw path: ids are unbounded)."""

    def __init__(self, app: ASGIApp, metrics: RequestMetrics):
        self.app = app
        self.metrics = metrics

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        started = time.perf_counter()
        status: dict[str, Any] = {"code": 500}

        async def send_wrapper(message: Message) -> None:
            if message["type"] == "http.response.start":
                status["code"] = message["status"]
            await send(message)

        try:
            await self.app(scope, receive, send_wrapper)
        finally:
            route = scope.get("route")
            label = getattr(route, "path", None) or "unmatched"
            self.metrics.observe(scope["method"], label, status["code"], started)
