"""The page's measure tool and plan panel against a real `plana3r serve` (private Redis, a real worker with
the embedded `tiny` model) on a real indoor pair (TUM RGB-D via DeMoN) with its true K and a baseline hint.

Two clicks on photo 1 in the result panel must give the distance that result.json's geometry gives: each
pixel's ray (view 1's K and pose) cut with the plane of labels.png at that pixel (normal·X + offset = 0),
computed here in Python from the downloaded files, to 1 mm.  The page names the scale source; the plan
panel shows the layout's warning and what was not drawn (or the plan, once the room stage labels kinds).
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest
from browser_util import block_outside
from live_server import LiveServer, live_server

from plana3r_core.export import images

pytestmark = [pytest.mark.browser, pytest.mark.slow]
KEY = "browser-measure-key-7c1e44a0b9d2"
JOB_TIMEOUT_S = 420  # a CPU worker on 2 shared cores


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    with live_server(tmp_path_factory.mktemp("serve"), api_key=KEY) as s:
        yield s


def _submit(server: LiveServer, pair: Path) -> str:
    import time

    K = json.loads((pair / "scene.json").read_text())["K"]
    files = [("images", (n, (pair / "rgb" / n).read_bytes(), "image/jpeg")) for n in ("0000.jpg", "0001.jpg")]
    data = {
        "intrinsics": json.dumps({"fx": K[0][0], "fy": K[1][1], "cx": K[0][2], "cy": K[1][2]}),
        "options": json.dumps(
            {"outputs": ["glb", "views", "json", "floorplan"], "scale": {"baseline_m": 0.3}}
        ),
    }
    auth = {"Authorization": f"Bearer {KEY}"}
    r = httpx.post(f"{server.url}/v1/jobs", files=files, data=data, headers=auth, timeout=60)
    assert r.status_code == 202, r.text
    url = f"{server.url}{r.headers['location']}"
    deadline = time.time() + JOB_TIMEOUT_S
    while (body := httpx.get(url, headers=auth).json())["status"] in ("queued", "running"):
        assert time.time() < deadline, server.log_tail()
        time.sleep(1.0)
    assert body["status"] == "succeeded", (body, server.log_tail())
    return body["id"]


def _geometry_point(result: dict, labels: np.ndarray, x: float, y: float) -> np.ndarray:
    """result.json's geometry at pixel (x, y) of view 1: the ray cut with the plane drawn there."""
    view = result["views"][0]
    K, T = np.asarray(view["K"]), np.asarray(view["T_1_from_k"])
    pid = int(labels[int(round(y)), int(round(x))])
    plane = next(p for p in result["planes"] if p["id"] == pid)
    d = T[:3, :3] @ (np.linalg.inv(K) @ [x, y, 1.0])
    o = T[:3, 3]
    n = np.asarray(plane["normal"])
    s = -(n @ o + plane["offset"]) / (n @ d)
    return o + s * d


def test_two_clicks_give_the_distance_of_result_json_geometry(
    page, server: LiveServer, real_pair_dir: Path, artifacts_dir: Path
) -> None:
    job = _submit(server, real_pair_dir)
    auth = {"Authorization": f"Bearer {KEY}"}
    result = httpx.get(f"{server.url}/v1/jobs/{job}/result", headers=auth).json()
    labels = images.read_png(
        httpx.get(f"{server.url}/v1/jobs/{job}/views/0/labels.png", headers=auth).content
    )
    outside = block_outside(page, server.url)
    page.goto(server.url + "/")
    page.wait_for_selector("body[data-ready=true]")
    page.fill("#api-key", KEY)
    page.dispatch_event("#api-key", "change")
    page.goto(f"{server.url}/#job={job}")
    page.reload()
    page.wait_for_selector("#measure-canvas[data-state=ready]", timeout=120_000)
    canvas = page.locator("#measure-canvas")
    canvas.scroll_into_view_if_needed()
    box = canvas.bounding_box()
    H, W = labels.shape
    # two pixels on planes, well inside the image
    planar = np.argwhere(labels[H // 4 : 3 * H // 4, W // 8 : 7 * W // 8] > 0) + [H // 4, W // 8]
    assert len(planar) > 100, "the tiny model drew no plane in the middle of view 1"
    a, b = planar[len(planar) // 10], planar[(9 * len(planar)) // 10]
    clicks = []
    for row, col in (a, b):  # the canvas position of pixel centre (col, row): (col + 0.5) * its scale
        at = {"x": (col + 0.5) * box["width"] / W, "y": (row + 0.5) * box["height"] / H}
        canvas.hover(position=at)
        page.wait_for_selector(f"#measure-hover[data-plane='{labels[row, col]}']")
        hover = page.inner_text("#measure-hover")
        assert hover.startswith(f"plane {labels[row, col]} · "), hover  # kind and dimensions on hover
        assert " m" in hover and "m²" in hover
        canvas.click(position=at)
        clicks.append((col, row))
    page.wait_for_selector("#measure-result[data-distance-m]")
    shown = float(page.get_attribute("#measure-result", "data-distance-m"))
    points = json.loads(page.get_attribute("#measure-result", "data-points"))
    assert [p["view"] for p in points] == [0, 0]
    for p, (col, row) in zip(points, clicks, strict=True):
        px = W / box["width"]  # photo pixels per CSS pixel (the mouse lands on whole CSS pixels)
        assert abs(p["x"] - col) <= px and abs(p["y"] - row) <= px  # the clicked pixels
        assert p["plane"] == int(labels[int(round(p["y"])), int(round(p["x"]))])
    X = [_geometry_point(result, labels, p["x"], p["y"]) for p in points]
    assert shown == pytest.approx(float(np.linalg.norm(X[0] - X[1])), abs=1e-3)
    assert page.inner_text("#measure-result") == f"{shown:.3f} m"
    assert page.get_attribute("#measure-scale", "data-source") == "baseline"
    assert "baseline you gave" in page.inner_text("#measure-scale")
    assert page.get_attribute("#measure-canvas", "data-points") == "2"
    # the plan panel: the layout's warning, and the drawings listed as skipped or shown
    page.wait_for_selector("#plan-panel:not([hidden])")
    assert result["layout_warning"] and page.inner_text("#plan-warning").startswith("Floor plan: ")
    skipped = {s["output"] for s in result["skipped_outputs"]}
    text = page.inner_text("#plan-downloads")
    assert "layout.json" in text
    for name in ("floorplan.svg", "floorplan.dxf"):
        assert (f"{name} not made" in text) == (name in skipped)
    page.locator("#result-panel").screenshot(path=str(artifacts_dir / "measure_tool.png"))
    # in the 3D view: two clicks on the drawn planes give a distance too (its points marked in the scene)
    page.wait_for_selector("#viewer[data-state=ready]", timeout=60_000)
    page.check("#measure-3d")
    viewer = page.locator("#viewer")
    viewer.scroll_into_view_if_needed()
    vb = viewer.bounding_box()
    hits = 0
    for fx, fy in ((0.5, 0.45), (0.45, 0.6), (0.55, 0.35), (0.4, 0.5), (0.6, 0.55)):
        viewer.click(position={"x": fx * vb["width"], "y": fy * vb["height"]})
        pts = page.get_attribute("#measure-result", "data-points")
        if pts and json.loads(pts)[0]["view"] == -1:
            hits = 2
            break
    assert hits == 2, "two clicks on the 3D view gave no distance"
    d3 = float(page.get_attribute("#measure-result", "data-distance-m"))
    assert 0 < d3 < 20
    assert outside == [], outside
    assert page.log.unexpected(allowed=("status of 401",)) == []
