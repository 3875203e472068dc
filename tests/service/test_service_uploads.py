"""Upload validation without a server: the cheap image checks are exactly as strict as a full decode.

`check_image` decodes a JPEG with the DCT scaled to 1/8 (and only luma taken to pixels for a colour JPEG).
libjpeg still walks the whole entropy-coded stream, so every damaged file a full decode rejects must be
rejected here too, and nothing a full decode accepts may be refused.
"""

from __future__ import annotations

import io
import random
import struct
import zlib

import numpy as np
import pytest
from PIL import Image
from svc_helpers import jpeg_scan_start, photo_jpeg

from jobs.settings import Settings
from service import png_check
from service.problems import ProblemError
from service.uploads import check_image

SETTINGS = Settings()


def _corrupt(rng: random.Random, good: bytes, start: int, max_len: int, ops: tuple[str, ...]):
    """One seeded corruption of `good` at or after byte `start`: (data, description)."""
    op = rng.choice(ops)
    at = rng.randrange(start, len(good) - 2)
    n = rng.randrange(1, max_len)
    junk = bytes(rng.randrange(256) for _ in range(n))
    if op == "truncate":
        data = good[:at]
    elif op == "overwrite":
        data = good[:at] + junk + good[at + n :]
    elif op == "insert":
        data = good[:at] + junk + good[at:]
    elif op == "delete":
        data = good[:at] + good[at + n :]
    else:  # flip one bit
        flipped = bytearray(good)
        flipped[at] ^= 1 << rng.randrange(8)
        data = bytes(flipped)
    return data, (op, at, n)


def _full_decode_ok(data: bytes) -> bool:
    try:
        with Image.open(io.BytesIO(data)) as im:
            im.load()
        return True
    except Exception:
        return False


def _check_ok(data: bytes) -> bool:
    try:
        check_image(data, "image/jpeg", 0, SETTINGS)
        return True
    except ProblemError as exc:
        assert exc.kind.slug in ("invalid-image", "unsupported-media-type"), exc.kind
        return False


GOOD = photo_jpeg()


@pytest.mark.parametrize("mode", ["RGB", "L", "CMYK"])
def test_valid_jpegs_accepted_with_their_size(mode):
    data = photo_jpeg(mode=mode)
    img = check_image(data, "image/jpeg", 0, SETTINGS)
    assert (img.width, img.height, img.ext) == (320, 240, "jpg")
    assert img.data is data


@pytest.mark.parametrize(
    "name",
    ["truncated in the scan", "truncated before EOI", "random bytes mid-scan", "marker injected mid-scan"],
)
def test_damaged_jpeg_stream_rejected(name):
    start = jpeg_scan_start(GOOD)
    mid = (start + len(GOOD)) // 2
    if name == "truncated in the scan":
        data = GOOD[:mid]
    elif name == "truncated before EOI":
        data = GOOD[:-2]
    elif name == "random bytes mid-scan":
        rng = random.Random(1)
        data = GOOD[:mid] + bytes(rng.randrange(256) for _ in range(2000)) + GOOD[mid + 2000 :]
    else:
        data = GOOD[:mid] + b"\xff\xc4" + GOOD[mid:]
    assert not _full_decode_ok(data)  # the case really is damaged, not just unusual
    with pytest.raises(ProblemError) as exc:
        check_image(data, "image/jpeg", 0, SETTINGS)
    assert exc.value.kind.slug == "invalid-image" and "cannot be decoded" in exc.value.detail


def test_reduced_decode_as_strict_as_full_decode():
    """Many seeded corruptions of the entropy-coded data: the verdicts of check_image and of a full
    decode agree on every one (and both verdicts occur, so the comparison means something)."""
    rng = random.Random(7)
    start = jpeg_scan_start(GOOD)
    verdicts = {True: 0, False: 0}
    for _ in range(60):
        data, what = _corrupt(rng, GOOD, start, 400, ("truncate", "overwrite", "insert", "delete"))
        full = _full_decode_ok(data)
        assert _check_ok(data) == full, what
        verdicts[full] += 1
    assert verdicts[True] > 0 and verdicts[False] > 0, verdicts


def test_pixel_cap_checked_from_the_header_before_decoding():
    """A JPEG whose header claims more pixels than allowed is refused without decoding its data."""
    small = Settings(max_image_pixels=320 * 240 - 1)
    with pytest.raises(ProblemError) as exc:
        check_image(GOOD[: jpeg_scan_start(GOOD) + 10], "image/jpeg", 0, small)  # no decodable data at all
    assert exc.value.kind.slug == "image-too-large"


# ---------------------------------------------------------------- PNG: inflate-only proof, else full decode


def _png(mode: str, w: int = 160, h: int = 120) -> bytes:
    img = Image.open(io.BytesIO(photo_jpeg(w, h)))
    img = Image.fromarray(np.asarray(img.convert("L")).astype(np.uint16) * 257) if mode == "I;16" else img
    img = img if mode in ("RGB", "I;16") else img.convert(mode)
    buf = io.BytesIO()
    img.save(buf, format="PNG")
    return buf.getvalue()


def _png_chunk(kind: bytes, body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))


def _png_from_rows(w: int, h: int, rows: bytes) -> bytes:
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0)  # 8-bit grey
    return (
        png_check.SIGNATURE
        + _png_chunk(b"IHDR", ihdr)
        + _png_chunk(b"IDAT", zlib.compress(rows))
        + _png_chunk(b"IEND", b"")
    )


@pytest.mark.parametrize("mode", ["RGB", "RGBA", "L", "LA", "P", "I;16"])
def test_valid_pngs_proven_complete_without_decoding(mode):
    data = _png(mode)
    assert png_check.png_data_complete(data)
    img = check_image(data, "image/png", 0, SETTINGS)
    assert (img.width, img.height, img.ext) == (160, 120, "png")


def test_png_not_proven_complete_falls_back_to_pillow():
    """A bad filter byte or a missing row is not proven complete; Pillow's decode then decides: it refuses
    the bad filter byte, and (leniently) accepts a stream that ends one row early."""
    w, h = 40, 40
    good = bytes([0] + [7] * w) * h
    assert png_check.png_data_complete(_png_from_rows(w, h, good))
    bad_filter = _png_from_rows(w, h, good[: 10 * (w + 1)] + bytes([9]) + good[10 * (w + 1) + 1 :])
    assert not png_check.png_data_complete(bad_filter) and not _full_decode_ok(bad_filter)
    with pytest.raises(ProblemError) as exc:
        check_image(bad_filter, "image/png", 0, SETTINGS)
    assert exc.value.kind.slug == "invalid-image"
    short = _png_from_rows(w, h, good[: -(w + 1)])
    assert not png_check.png_data_complete(short) and _full_decode_ok(short)
    assert check_image(short, "image/png", 0, SETTINGS).height == h


def test_png_check_agrees_with_a_full_decode_on_damaged_files():
    """Seeded damage anywhere after the signature: check_image's verdict equals open + full decode's on
    every file (the inflate-only proof never accepts a file Pillow refuses)."""
    rng = random.Random(11)
    verdicts = {True: 0, False: 0}
    for mode in ("RGB", "P", "L"):
        good = _png(mode)
        for _ in range(120):
            data, what = _corrupt(rng, good, 8, 300, ("truncate", "overwrite", "insert", "delete", "flip"))
            full = _full_decode_ok(data)
            try:
                check_image(data, "image/png", 0, SETTINGS)
                ours = True
            except ProblemError:
                ours = False
            assert ours == full, (mode, *what)
            verdicts[full] += 1
    assert verdicts[True] > 0 and verdicts[False] > 0, verdicts


# ---------------------------------------------------------------- HEIC/HEIF (pillow-heif)


def _heic(w: int = 160, h: int = 120) -> bytes:
    from svc_helpers import exif_photo

    rng = np.random.default_rng(3)
    base = np.linspace(0, 255, w * h * 3).reshape(h, w, 3)
    return exif_photo((base + rng.normal(0, 20, base.shape)).clip(0, 255).astype(np.uint8), fmt="HEIF")


def test_heic_pixel_limit_is_checked_before_decoding(monkeypatch):
    from pillow_heif.as_plugin import HeifImageFile

    def no_decode(self):
        raise AssertionError("decoded before the pixel limit was checked")

    monkeypatch.setattr(HeifImageFile, "load", no_decode)
    with pytest.raises(ProblemError) as info:
        check_image(_heic(), "image/heic", 0, Settings(max_image_pixels=160 * 120 - 1))
    assert info.value.kind.slug == "image-too-large" and "160x120" in info.value.detail


def test_heic_is_decoded_and_damage_is_invalid_image():
    good = _heic()
    img = check_image(good, "image/heic", 0, SETTINGS)
    assert (img.ext, img.width, img.height) == ("heic", 160, 120)
    rng = random.Random(7)
    start = good.index(b"mdat") + 4  # the coded image
    rejected = 0
    for _ in range(30):
        data, how = _corrupt(rng, good, start, 64, ("truncate", "overwrite", "delete"))
        try:
            check_image(data, "image/heic", 0, SETTINGS)
            accepted = True
        except ProblemError as exc:
            assert exc.kind.slug == "invalid-image", (how, exc.detail)  # a damaged HEIC is still a HEIC
            accepted = False
            rejected += 1
        assert accepted == _full_decode_ok(data), how  # as strict as a full decode, never stricter
    assert rejected >= 5, rejected
