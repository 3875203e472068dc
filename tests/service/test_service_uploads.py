"""Upload validation without a server: the reduced-size JPEG check is exactly as strict as a full decode.

`check_image` decodes a JPEG with the DCT scaled to 1/8 (and only luma taken to pixels for a colour JPEG).
libjpeg still walks the whole entropy-coded stream, so every damaged file a full decode rejects must be
rejected here too, and nothing a full decode accepts may be refused.
"""

from __future__ import annotations

import io
import random

import pytest
from PIL import Image
from svc_helpers import jpeg_scan_start, photo_jpeg

from service.problems import ProblemError
from service.settings import Settings
from service.uploads import check_image

SETTINGS = Settings()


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
        op = rng.choice(["truncate", "overwrite", "insert", "delete"])
        at = rng.randrange(start, len(GOOD) - 2)
        n = rng.randrange(1, 400)
        junk = bytes(rng.randrange(256) for _ in range(n))
        if op == "truncate":
            data = GOOD[:at]
        elif op == "overwrite":
            data = GOOD[:at] + junk + GOOD[at + n :]
        elif op == "insert":
            data = GOOD[:at] + junk + GOOD[at:]
        else:
            data = GOOD[:at] + GOOD[at + n :]
        full = _full_decode_ok(data)
        assert _check_ok(data) == full, (op, at, n)
        verdicts[full] += 1
    assert verdicts[True] > 0 and verdicts[False] > 0, verdicts


def test_pixel_cap_checked_from_the_header_before_decoding():
    """A JPEG whose header claims more pixels than allowed is refused without decoding its data."""
    small = Settings(max_image_pixels=320 * 240 - 1)
    with pytest.raises(ProblemError) as exc:
        check_image(GOOD[: jpeg_scan_start(GOOD) + 10], "image/jpeg", 0, small)  # no decodable data at all
    assert exc.value.kind.slug == "image-too-large"
