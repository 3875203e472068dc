"""Multipart parsing with a per-image byte cap enforced while the body streams in.

Starlette's parser spools file parts to disk and leaves size checks to the caller, so an oversized image
inside the whole-request cap would be received whole before being refused. This subclass counts each file
part's bytes as the parser sees them and aborts the parse (and the upload) as soon as one passes the cap.

The body stream is read with an idle timeout and an overall time limit (`UploadStalledError`), so a
client that stops sending mid-upload does not hold a connection and a spooled file forever.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncGenerator
from contextlib import aclosing

from starlette.datastructures import FormData, Headers
from starlette.formparsers import MultiPartException, MultiPartParser
from starlette.requests import Request


class FilePartTooLargeError(MultiPartException):
    def __init__(self, index: int, limit: int):
        super().__init__(f"image {index} is larger than {limit} bytes")
        self.index = index
        self.limit = limit


class LimitedMultiPartParser(MultiPartParser):
    def __init__(self, headers: Headers, stream: AsyncGenerator[bytes, None], *, max_file_bytes: int, **kw):
        super().__init__(headers, stream, **kw)
        self.max_file_bytes = max_file_bytes
        self._part_bytes = 0

    def on_part_begin(self) -> None:
        super().on_part_begin()
        self._part_bytes = 0

    def on_part_data(self, data: bytes, start: int, end: int) -> None:
        if self._current_part.file is not None:
            self._part_bytes += end - start
            if self._part_bytes > self.max_file_bytes:
                raise FilePartTooLargeError(self._current_files - 1, self.max_file_bytes)
        super().on_part_data(data, start, end)


class UploadStalledError(Exception):
    """The client sent no body data for `idle_s`, or the whole upload took longer than `total_s`."""

    def __init__(self, message: str, received: int):
        super().__init__(message)
        self.received = received


async def _timed(stream: AsyncGenerator[bytes, None], idle_s: float, total_s: float):
    """`stream`, but raising UploadStalledError after `idle_s` without data or `total_s` in all."""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + total_s
    received = 0
    while True:
        wait = min(idle_s, deadline - loop.time())
        if wait <= 0:
            raise UploadStalledError(f"the upload took longer than {total_s:g} s", received)
        try:
            chunk = await asyncio.wait_for(anext(stream), wait)
        except StopAsyncIteration:
            return
        except TimeoutError:
            if loop.time() >= deadline:
                raise UploadStalledError(f"the upload took longer than {total_s:g} s", received) from None
            raise UploadStalledError(
                f"the upload stalled: no data for {idle_s:g} s after {received} bytes", received
            ) from None
        received += len(chunk)
        yield chunk


async def parse_form(
    request: Request,
    *,
    max_file_bytes: int,
    max_files: int,
    max_fields: int,
    max_part_size: int,
    idle_timeout_s: float = 30.0,
    max_upload_s: float = 300.0,
) -> FormData:
    """Parse a multipart/form-data request body (raises MultiPartException subclasses on bad input,
    UploadStalledError on a stalled or endless upload)."""
    async with (
        aclosing(request.stream()) as raw,
        aclosing(_timed(raw, idle_timeout_s, max_upload_s)) as stream,
    ):
        parser = LimitedMultiPartParser(
            request.headers,
            stream,
            max_file_bytes=max_file_bytes,
            max_files=max_files,
            max_fields=max_fields,
            max_part_size=max_part_size,
        )
        return await parser.parse()
