"""options.scale through the API: every bad hint is a 422 problem+json naming the field, before queueing."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import AUTH_A
from svc_helpers import intr, png_bytes

PROBLEM = "application/problem+json"
I4 = np.eye(4).tolist()
SHEAR = [[1, 0.5, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]
KD = {"p": [5, 5], "q": [40, 30], "distance_m": 1.0}  # inside the 64x48 test images


def _post(client, scale_raw: str, n: int = 2):
    files = [("images", (f"{k}.png", png_bytes(), "image/png")) for k in range(n)]
    data = {"intrinsics": json.dumps(intr()), "options": '{"scale": ' + scale_raw + "}"}
    return client.post("/v1/jobs", files=files, data=data, headers=AUTH_A)


BAD = {
    "nan baseline": ('{"baseline_m": NaN}', 2, "scale.baseline_m", "finite"),
    "infinite baseline": ('{"baseline_m": Infinity}', 2, "scale.baseline_m", "finite"),
    "zero baseline": ('{"baseline_m": 0}', 2, "scale.baseline_m", "> 0"),
    "negative baseline": ('{"baseline_m": -1}', 2, "scale.baseline_m", "> 0"),
    "absurd baseline": ('{"baseline_m": 5000}', 2, "scale.baseline_m", "range"),
    "baselines for the wrong pairs": ('{"baseline_m": [0.2, 0.3]}', 2, "scale.baseline_m", "adjacent pair"),
    "baseline with one view": ('{"baseline_m": 0.2}', 1, "scale.baseline_m", "two views"),
    "absurd distance": (json.dumps({"known_distance": KD | {"distance_m": 1e6}}), 2,
                        "scale.known_distance.distance_m", "range"),
    "nan distance": (json.dumps({"known_distance": KD | {"distance_m": float("nan")}}), 2,
                     "scale.known_distance.distance_m", "finite"),
    "point outside": (json.dumps({"known_distance": KD | {"p": [64.5, 3]}}), 2, "scale.known_distance.p",
                      "outside"),
    "point outside below": (json.dumps({"known_distance": KD | {"q": [3, 48]}}), 2,
                            "scale.known_distance.q", "outside"),
    "points too close": (json.dumps({"known_distance": KD | {"q": [7, 6]}}), 2, "scale.known_distance",
                         "px apart"),
    "view out of range": (json.dumps({"known_distance": KD | {"view": 3}}), 2, "scale.known_distance.view",
                          "view 3"),
    "wrong number of poses": (json.dumps({"poses": [I4, I4, I4]}), 2, "scale.poses", "one per view"),
    "one pose": (json.dumps({"poses": [I4]}), 2, "scale.poses", "at least 2"),
    "non-rigid pose": (json.dumps({"poses": [I4, SHEAR]}), 2, "scale.poses", "not a rotation"),
    "scaled pose": (json.dumps({"poses": [I4, np.diag([2.0, 2, 2, 1]).tolist()]}), 2, "scale.poses", "rigid"),
    "bad last row": (json.dumps({"poses": [I4, (2 * np.eye(4)).tolist()]}), 2, "scale.poses", "last row"),
    "bad convention": (json.dumps({"poses": [I4, I4], "convention": "unity"}), 2, "scale.convention", ""),
    "two kinds": (json.dumps({"baseline_m": 0.3, "known_distance": KD}), 2, "scale", "exactly one"),
    "no kind": ("{}", 2, "scale", "exactly one"),
    "unknown kind": ('{"height_m": 1.6}', 2, "scale.height_m", ""),
}  # fmt: skip


@pytest.mark.parametrize("case", list(BAD))
def test_bad_scale_hint_is_422_naming_the_field(client, rconn, case):
    raw, n, field, words = BAD[case]
    r = _post(client, raw, n)
    assert r.status_code == 422, r.text
    assert r.headers["content-type"].startswith(PROBLEM)
    body = r.json()
    assert body["type"].endswith("/invalid-options")
    assert f"{field}:" in body["detail"] and words in body["detail"], body["detail"]
    assert "Traceback" not in r.text
    assert int(rconn.llen("rq:queue:plana3r-tiny")) == 0


@pytest.mark.parametrize(
    "scale",
    [
        {"baseline_m": 0.25},
        {"baseline_m": [0.25, 0.4]},
        {"known_distance": KD | {"view": 2}},
        {"poses": [I4, I4, I4], "convention": "arkit"},
    ],
)
def test_good_scale_hints_are_queued(client, rconn, scale):
    r = _post(client, json.dumps(scale), 3)
    assert r.status_code == 202, r.text
    assert int(rconn.llen("rq:queue:plana3r-tiny")) == 1


def _stored_rotated_jpeg() -> bytes:
    """A 64 x 48 JPEG with EXIF orientation 6 (rotate 90 degrees clockwise for display): upright 48 x 64."""
    import io

    from PIL import Image

    buf = io.BytesIO()
    exif = Image.Exif()
    exif[0x0112] = 6
    Image.new("RGB", (64, 48), (120, 80, 40)).save(buf, format="JPEG", exif=exif.tobytes())
    return buf.getvalue()


@pytest.mark.parametrize(
    ("p", "q", "status"),
    [
        ([5, 5], [40, 60], 202),  # q lies below the stored photo (48 rows) but inside the upright one (64)
        ([60, 10], [5, 5], 422),  # p inside the stored photo (64 columns), right of the upright one (48)
    ],
)
def test_known_distance_points_are_upright_pixels(client, rconn, p, q, status):
    """Known-distance pixels of a photo stored rotated are checked against the upright size (docs/api.md
    "Orientation"), the image the page draws and the worker uses."""
    files = [("images", (f"{k}.jpg", _stored_rotated_jpeg(), "image/jpeg")) for k in range(2)]
    scale = {"known_distance": {"view": 0, "p": p, "q": q, "distance_m": 1.0}}
    data = {"intrinsics": json.dumps(intr(48, 64)), "options": json.dumps({"scale": scale})}
    r = client.post("/v1/jobs", files=files, data=data, headers=AUTH_A)
    assert r.status_code == status, r.text
    if status == 422:
        detail = r.json()["detail"]
        assert "scale.known_distance.p:" in detail and "(48x64 pixels)" in detail, detail
    assert int(rconn.llen("rq:queue:plana3r-tiny")) == (1 if status == 202 else 0)
