"""options.frame through the API: a bad value is a 422 problem+json naming the field, before queueing; the two
frames are accepted."""

from __future__ import annotations

import json

import pytest
from conftest import AUTH_A
from svc_helpers import intr, png_bytes

PROBLEM = "application/problem+json"


def _post(client, options: str):
    files = [("images", (f"{k}.png", png_bytes(), "image/png")) for k in range(2)]
    data = {"intrinsics": json.dumps(intr()), "options": options}
    return client.post("/v1/jobs", files=files, data=data, headers=AUTH_A)


@pytest.mark.parametrize("raw", ['"upright"', '"Gravity"', "1", "null", '["gravity"]'])
def test_bad_frame_is_422_naming_the_field(client, rconn, raw):
    r = _post(client, '{"frame": ' + raw + "}")
    assert r.status_code == 422, r.text
    assert r.headers["content-type"].startswith(PROBLEM)
    body = r.json()
    assert body["type"].endswith("/invalid-options")
    assert body["detail"].startswith("options: frame: "), body["detail"]  # options.frame
    assert "'camera' or 'gravity'" in body["detail"], body["detail"]
    assert int(rconn.llen("rq:queue:plana3r-tiny")) == 0


@pytest.mark.parametrize("frame", ["camera", "gravity"])
def test_both_frames_are_queued(client, rconn, frame):
    r = _post(client, json.dumps({"frame": frame}))
    assert r.status_code == 202, r.text
    assert int(rconn.llen("rq:queue:plana3r-tiny")) == 1
