"""uvicorn's httptools protocol with a header read timeout (uvicorn itself has none).

A connection whose request line and headers are not complete `PLANA3R_HEADER_TIMEOUT_S` after it opened
(or after the first byte of a keep-alive request) gets a 408 and is closed, so half-sent headers cannot
hold connections open forever. Selected with `uvicorn --http service.http_protocol:HeaderTimeoutProtocol`
(`service.processes.api_argv`, the API image). Body read timeouts are the app's (service.multipart).
"""

from __future__ import annotations

import asyncio
import logging
import os

from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol

logger = logging.getLogger(__name__)

_REQUEST_TIMEOUT = b"HTTP/1.1 408 Request Timeout\r\nconnection: close\r\ncontent-length: 0\r\n\r\n"


def header_timeout_s() -> float:
    return float(os.environ.get("PLANA3R_HEADER_TIMEOUT_S") or 10.0)


class HeaderTimeoutProtocol(HttpToolsProtocol):
    _header_timer: asyncio.TimerHandle | None = None

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        self._arm_header_timer()

    def on_message_begin(self) -> None:
        super().on_message_begin()
        if self._header_timer is None:
            self._arm_header_timer()

    def on_headers_complete(self) -> None:
        self._cancel_header_timer()
        super().on_headers_complete()

    def connection_lost(self, exc: Exception | None) -> None:
        self._cancel_header_timer()
        super().connection_lost(exc)

    def _arm_header_timer(self) -> None:
        self._header_timer = self.loop.call_later(header_timeout_s(), self._on_header_timeout)

    def _cancel_header_timer(self) -> None:
        if self._header_timer is not None:
            self._header_timer.cancel()
            self._header_timer = None

    def _on_header_timeout(self) -> None:
        self._header_timer = None
        if self.transport.is_closing():
            return
        logger.info("closing a connection that sent no complete headers in %.0f s", header_timeout_s())
        self.transport.write(_REQUEST_TIMEOUT)
        self.transport.close()
