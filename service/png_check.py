"""A fast proof that a PNG's image data is complete, without decoding it to pixels.

A PNG decodes when its IDAT data inflates to at least `height` rows of `1 + row bytes` and every row starts
with a known filter type (0-4); unfiltering into pixels cannot fail after that. `png_data_complete` checks
exactly that, streaming: the data is inflated (ISA-L when installed, ~2x zlib's speed) in bounded pieces, the
filter bytes are checked and the output is dropped. It costs ~2.5 ms for a 640x480 photo saved as PNG, where
Pillow's full decode costs ~6.5 ms.

It only ever proves a file good. Anything else (an inflate error, missing rows, a bad filter byte, an
interlaced file) answers False, and the caller then decodes the file with Pillow, whose verdict is final.
So this check can never refuse a PNG that Pillow decodes. A few damaged files decode anyway, for example
with a broken checksum after the last row.
"""

from __future__ import annotations

import struct
import zlib

try:
    from isal import isal_zlib as _inflate_mod

    _ERRORS: tuple[type[Exception], ...] = (zlib.error, _inflate_mod.IsalError)
except ImportError:  # pragma: no cover - isal is a pinned dependency; plain zlib gives the same answers
    _inflate_mod = zlib  # type: ignore[assignment]
    _ERRORS = (zlib.error,)

SIGNATURE = b"\x89PNG\r\n\x1a\n"
_CHANNELS = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}  # by colour type
_OUT_PIECE = 1 << 20  # inflate at most this many bytes at a time (a 1 MiB ceiling however compressible)


def png_data_complete(data: bytes) -> bool:
    """True when the image data provably decodes (complete, inflates cleanly, valid row filters); False
    when that is not shown (damaged, or interlaced): decode the file fully to decide."""
    if data[:8] != SIGNATURE or len(data) < 33 or data[12:16] != b"IHDR":
        return False
    w, h, depth, ctype, _comp, _filt, interlace = struct.unpack(">IIBBBBB", data[16:29])
    if interlace != 0 or ctype not in _CHANNELS or w == 0 or h == 0:
        return False
    stride = 1 + (w * _CHANNELS[ctype] * depth + 7) // 8
    need = h * stride  # bytes of filtered rows

    inflater = _inflate_mod.decompressobj()
    got = 0  # inflated bytes so far
    view = memoryview(data)
    pos, seen_idat = 8, False
    while pos + 8 <= len(data):
        length, ctype_ = struct.unpack(">I4s", view[pos : pos + 8])
        body = view[pos + 8 : min(pos + 8 + length, len(data))]
        pos += 12 + length
        if ctype_ != b"IDAT":
            if seen_idat:
                break  # the image data ends at the first other chunk after it
            continue
        seen_idat = True
        buf: bytes | memoryview = body
        while buf:
            try:
                out = inflater.decompress(buf, _OUT_PIECE)
            except _ERRORS:
                return False
            buf = inflater.unconsumed_tail
            if out:
                left = (need - got + stride - 1) // stride  # rows whose filter byte is still unchecked
                filters = out[(-got) % stride :: stride][:left]  # the filter bytes of the rows in `out`
                if filters and max(filters) > 4:
                    return False
                got += len(out)
                if got >= need:
                    return True
            if inflater.eof:
                return False  # the stream ended before the last row
            if not out and not buf:
                break
    return False  # the file ended (or its IDAT data did) before the last row
