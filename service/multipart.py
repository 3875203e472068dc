"""Multipart parsing with a per-image byte cap enforced while the body streams in.

Starlette's parser spools file parts to disk and leaves size checks to the caller, so an oversized image
inside the whole-request cap would be received whole before being refused. This subclass counts each file
part's bytes as the parser sees them and aborts the parse (and the upload) as soon as one passes the cap.
"""

from __future__ import annotations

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


async def parse_form(
    request: Request, *, max_file_bytes: int, max_files: int, max_fields: int, max_part_size: int
) -> FormData:
    """Parse a multipart/form-data request body (raises MultiPartException subclasses on bad input)."""
    async with aclosing(request.stream()) as stream:
        parser = LimitedMultiPartParser(
            request.headers,
            stream,
            max_file_bytes=max_file_bytes,
            max_files=max_files,
            max_fields=max_fields,
            max_part_size=max_part_size,
        )
        return await parser.parse()
