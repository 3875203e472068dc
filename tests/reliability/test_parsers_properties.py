"""Property tests of the upload parsers (hypothesis): arbitrary bytes, dimensions and JSON shapes give a
clean 4xx problem or a valid job -- never an exception.

The first tests drive the parsers directly (thousands of inputs, fast); the last one sends arbitrary
multipart uploads through the real app (TestClient + private Redis) and checks what was stored/queued.
"""

from __future__ import annotations

import io
import json
import math
import struct
import zlib

import pytest
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from PIL import Image
from rel_helpers import AUTH_A, assert_no_leak, assert_problem, intr, jpeg_bytes, make_settings, png_bytes

from jobs.settings import Settings
from service.app import create_app
from service.problems import ProblemError
from service.uploads import ImageIn, check_image, parse_intrinsics, parse_options

SETTINGS = Settings(max_image_pixels=4_000_000)

# ---------------------------------------------------------------- strategies

numbers = st.one_of(
    st.integers(),
    st.integers(min_value=-(10**400), max_value=10**400),  # beyond float range
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(min_value=-1e4, max_value=1e4),
    st.sampled_from([0, -0.0, 0.5, -0.5, 1e-300, 1e308, 63.5, 47.5, 64, 48]),
)
scalars = st.one_of(st.none(), st.booleans(), numbers, st.text(max_size=20))
json_values = st.recursive(
    scalars,
    lambda inner: st.one_of(
        st.lists(inner, max_size=5), st.dictionaries(st.text(max_size=6), inner, max_size=5)
    ),
    max_leaves=20,
)
k_objects = st.fixed_dictionaries(
    {},
    optional={"fx": numbers | scalars, "fy": numbers | scalars, "cx": numbers | scalars, "cy": numbers},
).map(dict) | st.builds(
    lambda k, extra: {**k, **extra},
    st.fixed_dictionaries({"fx": numbers, "fy": numbers, "cx": numbers, "cy": numbers}),
    st.dictionaries(st.sampled_from(["fz", "skew", "FX", ""]), scalars, max_size=1),
)
k_shapes = st.one_of(k_objects, st.lists(k_objects, max_size=5), json_values)


def _dump(v: object) -> str:
    try:
        return json.dumps(v)  # allow_nan: NaN/Infinity literals are sent too
    except (ValueError, OverflowError):
        return repr(v)


# hostile text that json.loads itself trips on
nasty_json = st.sampled_from(
    [
        "[" * 50_000,
        '{"fx":' * 20_000,
        '{"fx": ' + "9" * 5000 + ', "fy": 1, "cx": 1, "cy": 1}',
        '{"fx": 1' + "0" * 400 + ', "fy": 1, "cx": 1, "cy": 1}',
        '{"fx": 1e999, "fy": 1, "cx": 1, "cy": 1}',
        '{"fx": NaN, "fy": 1, "cx": 1, "cy": 1}',
        "\ud800",
        "\x00",
        "",
        "   ",
        "null",
        '"text"',
        '{"fx": 1, "fx": 2}',
    ]
)
raw_json = st.one_of(k_shapes.map(_dump), st.text(max_size=60), nasty_json)

dims = st.tuples(st.integers(1, 300), st.integers(1, 300))


def _images(wh: list[tuple[int, int]]) -> list[ImageIn]:
    return [ImageIn(b"", "png", w, h) for w, h in wh]


class _Verdicts:
    """Counts both outcomes of a property test: a check that passes for a parser that rejects (or accepts)
    everything proves nothing, so each test asserts that both verdicts occurred."""

    def __init__(self) -> None:
        self.accepted = 0
        self.rejected = 0

    def assert_both(self) -> None:
        assert self.accepted > 0 and self.rejected > 0, vars(self)


def _is_clean_4xx(exc: ProblemError) -> None:
    assert 400 <= exc.kind.status < 500, exc.kind
    assert exc.detail and isinstance(exc.detail, str)
    assert_no_leak(exc.detail)


# ---------------------------------------------------------------- intrinsics


def test_intrinsics_parser_never_raises_unexpectedly() -> None:
    seen = _Verdicts()

    @settings(max_examples=1500, deadline=None)
    @given(raw=raw_json, wh=st.lists(dims, min_size=1, max_size=4))
    def check(raw: str, wh: list) -> None:
        images = _images(wh)
        try:
            out = parse_intrinsics(raw, images)
        except ProblemError as exc:
            _is_clean_4xx(exc)
            seen.rejected += 1
            return
        seen.accepted += 1
        if out is None:  # no intrinsics: the worker finds them (EXIF, network or prior)
            assert raw.strip() == "" or all(v is None for v in json.loads(raw))
            return
        assert len(out) == len(images)
        for k, img in zip(out, images, strict=True):
            if k is None:  # this view's K is the worker's to find
                continue
            assert set(k) == {"fx", "fy", "cx", "cy"}
            assert all(isinstance(v, float) and math.isfinite(v) for v in k.values())
            assert k["fx"] > 0 and k["fy"] > 0
            assert -0.5 <= k["cx"] <= img.width - 0.5 and -0.5 <= k["cy"] <= img.height - 0.5
        json.dumps(out, allow_nan=False)  # what is stored must be strict JSON

    check()
    seen.assert_both()


@pytest.mark.parametrize(
    "raw",
    [
        '{"fx": 1' + "0" * 400 + ', "fy": 50, "cx": 30, "cy": 20}',  # int beyond float range
        '{"fx": ' + "9" * 5000 + ', "fy": 50, "cx": 30, "cy": 20}',  # beyond int-parsing digit limit
        "[" * 50_000,  # nesting beyond the recursion limit
    ],
)
def test_intrinsics_parser_hostile_json_is_422(raw: str) -> None:
    with pytest.raises(ProblemError) as info:
        parse_intrinsics(raw, _images([(64, 48), (64, 48)]))
    assert info.value.kind.slug == "invalid-intrinsics"


# ---------------------------------------------------------------- options


options_shapes = st.one_of(
    json_values,
    st.dictionaries(
        st.sampled_from(["model", "g_th", "outputs", "merge", "seed", "x"]), json_values, max_size=4
    ),
)


def test_options_parser_never_raises_unexpectedly() -> None:
    seen = _Verdicts()

    @settings(max_examples=800, deadline=None)
    @given(raw=st.one_of(options_shapes.map(_dump), st.text(max_size=40), nasty_json))
    def check(raw: str) -> None:
        try:
            opts = parse_options(raw, SETTINGS)
        except ProblemError as exc:
            _is_clean_4xx(exc)
            seen.rejected += 1
            return
        seen.accepted += 1
        assert opts.model in SETTINGS.models
        json.dumps(opts.model_dump(mode="json"), allow_nan=False)

    check()
    seen.assert_both()


# ---------------------------------------------------------------- images


def _png_with_header(w: int, h: int, bitdepth: int, colour: int, body: bytes) -> bytes:
    def chunk(t: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + t + data + struct.pack(">I", zlib.crc32(t + data) & 0xFFFFFFFF)

    ihdr = struct.pack(">IIBBBBB", w, h, bitdepth, colour, 0, 0, 0)
    sig = b"\x89PNG\r\n\x1a\n"
    return sig + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(body)) + chunk(b"IEND", b"")


def _webp(w: int = 40, h: int = 36) -> bytes:
    buf = io.BytesIO()
    Image.new("RGB", (w, h), (9, 99, 199)).save(buf, format="WEBP")
    return buf.getvalue()


VALID = [png_bytes(48, 40), jpeg_bytes(48, 40), _webp()]


@st.composite
def damaged(draw: st.DrawFn) -> bytes:
    data = bytearray(draw(st.sampled_from(VALID)))
    op = draw(st.sampled_from(["truncate", "flip", "splice", "keep"]))
    if op == "truncate":
        del data[draw(st.integers(0, len(data))) :]
    elif op == "flip":
        for _ in range(draw(st.integers(1, 8))):
            i = draw(st.integers(0, len(data) - 1))
            data[i] = draw(st.integers(0, 255))
    elif op == "splice":
        i = draw(st.integers(0, len(data)))
        data[i:i] = draw(st.binary(max_size=64))
    return bytes(data)


header_dims = st.one_of(
    st.integers(0, 70), st.integers(0, 2**31 - 1), st.sampled_from([30000, 65535, 2**32 - 1])
)
image_bytes = st.one_of(
    st.binary(max_size=512),
    damaged(),
    st.builds(
        _png_with_header,
        header_dims,
        header_dims,
        st.sampled_from([1, 2, 4, 8, 16, 3, 0]),
        st.sampled_from([0, 2, 3, 4, 6, 5]),
        st.binary(max_size=200),
    ),
    st.sampled_from(VALID),
)
content_types = st.one_of(
    st.sampled_from(["image/png", "image/jpeg", "image/webp", "application/octet-stream", "", None]),
    st.sampled_from(["text/plain", "image/gif", "IMAGE/PNG; charset=x", "image/png;q=1"]),
    st.text(max_size=20),
)


def test_image_check_never_raises_unexpectedly() -> None:
    seen = _Verdicts()

    @settings(max_examples=1500, deadline=None, suppress_health_check=[HealthCheck.too_slow])
    @given(data=image_bytes, ctype=content_types)
    def check(data: bytes, ctype: str | None) -> None:
        try:
            img = check_image(data, ctype, 0, SETTINGS)
        except ProblemError as exc:
            _is_clean_4xx(exc)
            seen.rejected += 1
            return
        seen.accepted += 1
        assert img.ext in ("png", "jpg", "webp")
        assert img.width * img.height <= SETTINGS.max_image_pixels
        assert min(img.width, img.height) >= SETTINGS.min_image_side
        with Image.open(io.BytesIO(img.data)) as again:  # what was accepted decodes to the size reported
            again.load()
            assert again.size == (img.width, img.height)

    check()
    seen.assert_both()


# ---------------------------------------------------------------- whole uploads through the app


@st.composite
def uploads(draw: st.DrawFn) -> tuple[list, dict[str, str]]:
    n = draw(st.integers(0, 18))
    w, h = draw(st.sampled_from([(64, 48), (48, 64), (40, 40)]))
    good = png_bytes(w, h)
    blobs = [draw(st.one_of(st.just(good), st.just(good), image_bytes)) for _ in range(n)]
    files = [("images", (f"../../{k}.png", b, draw(content_types) or "")) for k, b in enumerate(blobs)]
    data: dict[str, str] = {}
    kind = draw(st.sampled_from(["good", "good", "raw", "list", "absent"]))
    if kind == "good":
        data["intrinsics"] = json.dumps(intr(w, h))
    elif kind == "list":
        data["intrinsics"] = json.dumps([intr(w, h)] * draw(st.integers(0, n + 1)))
    elif kind == "raw":
        data["intrinsics"] = draw(raw_json)
    if draw(st.booleans()):
        data["options"] = draw(st.one_of(options_shapes.map(_dump), st.just('{"g_th": 0.4}')))
    return files, data


@pytest.fixture()
def roomy_client(redis_srv, data_dir, rconn):
    """The app with a queue long enough for every accepted example (no worker drains it here)."""
    rconn.flushdb()
    with TestClient(create_app(make_settings(redis_srv, data_dir, max_queue_length=100_000))) as c:
        yield c


def test_upload_endpoint_gives_clean_4xx_or_a_valid_job(roomy_client, rconn, data_dir) -> None:
    seen = _Verdicts()

    @settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
    @given(upload=uploads())
    def check(upload) -> None:
        client = roomy_client
        files, data = upload
        jobs_dir = data_dir / "jobs"
        before = {p.name for p in jobs_dir.iterdir()} if jobs_dir.exists() else set()
        queued_before = rconn.llen("rq:queue:plana3r-tiny")
        r = client.post("/v1/jobs", files=files or None, data=data, headers=AUTH_A)
        assert r.status_code < 500, r.text[:500]
        assert_no_leak(r.text)
        after = {p.name for p in jobs_dir.iterdir()} if jobs_dir.exists() else set()
        if r.status_code != 202:
            assert 400 <= r.status_code < 500
            assert_problem(r)
            assert rconn.llen("rq:queue:plana3r-tiny") == queued_before  # nothing enqueued
            assert after == before  # nothing written
            seen.rejected += 1
            return
        seen.accepted += 1
        body = r.json()
        assert body["status"] == "queued" and body["n_images"] == len(files)
        assert after - before == {body["id"]}
        assert rconn.llen("rq:queue:plana3r-tiny") == queued_before + 1
        inputs = jobs_dir / body["id"] / "inputs"
        names = sorted(p.name for p in inputs.iterdir())
        assert "request.json" in names and len(names) == len(files) + 1  # client file names never used
        req = json.loads((inputs / "request.json").read_text())
        given = req["intrinsics"] or [None] * len(files)  # None: the worker finds K (EXIF, network, prior)
        assert len(given) == len(files)
        for k, (w, h) in zip(given, req["sizes"], strict=True):
            if k is None:
                continue
            assert k["fx"] > 0 and k["fy"] > 0 and -0.5 <= k["cx"] <= w - 0.5 and -0.5 <= k["cy"] <= h - 0.5

    check()
    seen.assert_both()


@pytest.mark.parametrize(
    "field,raw",
    [
        ("intrinsics", "[" * 50_000),
        ("intrinsics", '{"fx": 1' + "0" * 400 + ', "fy": 50, "cx": 30, "cy": 20}'),
        ("options", "[" * 50_000),
        ("options", '{"g_th": ' + "9" * 5000 + "}"),
    ],
)
def test_hostile_json_fields_are_422_through_the_api(roomy_client, rconn, field, raw) -> None:
    files, data = good_form_fields()
    data[field] = raw
    r = roomy_client.post("/v1/jobs", files=files, data=data, headers=AUTH_A)
    body = assert_problem(r, 422)
    assert body["type"].endswith("/invalid-intrinsics" if field == "intrinsics" else "/invalid-options")
    assert rconn.llen("rq:queue:plana3r-tiny") == 0


def good_form_fields() -> tuple[list, dict[str, str]]:
    return [
        ("images", ("a.png", png_bytes(), "image/png")),
        ("images", ("b.png", png_bytes(), "image/png")),
    ], {"intrinsics": json.dumps(intr())}
