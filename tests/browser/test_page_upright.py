"""The 3D view's "upright" toggle, in a real browser, on the product's own GLB (export/glb.py) of a tilted
synthetic room (fake_api.room_glb: floor 1.2 m below camera 1, pitched 20° down and rolled 6°, its truth as
the gravity): the toggle levels the floor at glTF y = 0 and changes the picture; a scene written with
options.frame "gravity" opens upright and can be turned back to camera 1's frame."""

from __future__ import annotations

import json
from pathlib import Path

import httpx
import numpy as np
import pytest
from browser_util import canvas_stats
from fake_api import FakeApi, room_glb, room_t_level_from_1

from plana3r_core.export.glb import read_glb_json

pytestmark = pytest.mark.browser
TOL = 0.01  # metres


def _floor_node() -> str:
    """The plane whose normal is the truth's floor normal (camera 1 frame), by the GLB's own plane extras."""
    up_1 = np.linalg.inv(room_t_level_from_1())[:3, :3] @ [0, -1.0, 0]
    planes = read_glb_json(room_glb())["scenes"][0]["extras"]["planes"]
    best = max(planes, key=lambda p: np.dot(p["normal"], up_1))
    assert np.dot(best["normal"], up_1) > 0.999
    return f"plane_{best['plane_id']:03d}"


def _bounds(page, name: str) -> np.ndarray:
    return np.array(page.evaluate(f"document.getElementById('viewer').sceneViewer.nodeBounds('{name}')"))


def _open_job(page, api, frame: str) -> None:
    files = [("images", (f"{k}.png", _png(), "image/png")) for k in range(2)]
    r = httpx.post(api.url + "/v1/jobs", files=files, data={"options": json.dumps({"frame": frame})})
    assert r.status_code == 202, r.text
    page.goto(api.url + f"/#job={r.json()['id']}")
    page.wait_for_selector("body[data-job-status=succeeded]")
    page.wait_for_selector("#viewer[data-state=ready]")


def _png() -> bytes:
    import io

    from PIL import Image

    buf = io.BytesIO()
    Image.new("RGB", (640, 480), (120, 110, 100)).save(buf, format="PNG")
    return buf.getvalue()


def test_upright_toggle_levels_the_floor(page, artifacts_dir: Path) -> None:
    floor = _floor_node()
    with FakeApi(room=True) as api:
        _open_job(page, api, "camera")
        box = page.locator("#upright")
        assert box.is_enabled() and not box.is_checked()  # off by default: gravity not yet proven
        assert page.get_attribute("#viewer", "data-upright") == "false"
        lo, hi = _bounds(page, floor)
        assert hi[1] - lo[1] > 0.5  # camera 1's frame: the floor of a camera pitched 20° down is tilted
        before = page.locator("#viewer").screenshot()
        assert canvas_stats(page)["fraction"] > 0.05

        box.check()
        page.wait_for_selector("#viewer[data-upright=true]")
        lo, hi = _bounds(page, floor)
        assert abs(lo[1]) < TOL and abs(hi[1]) < TOL, (lo, hi)  # level, at glTF y = 0 (the world's z = 0)
        walls = [_bounds(page, f"plane_{i:03d}") for i in (1, 2, 3) if f"plane_{i:03d}" != floor]
        assert all(w[0][1] > -TOL and w[1][1] > 2.0 for w in walls)  # the walls stand on it, 2.4 m tall
        after = page.locator("#viewer").screenshot()
        assert after != before
        assert canvas_stats(page)["fraction"] > 0.05  # re-framed: the scene still fills the view
        assert "gravity from lines" in page.inner_text("#frame-note")
        page.locator("#result-panel").screenshot(path=str(artifacts_dir / "upright_on.png"))

        box.uncheck()
        page.wait_for_selector("#viewer[data-upright=false]")
        lo, hi = _bounds(page, floor)
        assert hi[1] - lo[1] > 0.5
        assert "Camera 1's frame" in page.inner_text("#frame-note")
        assert page.log.unexpected() == []


def test_a_gravity_frame_scene_opens_upright(page) -> None:
    floor = _floor_node()
    with FakeApi(room=True) as api:
        _open_job(page, api, "gravity")
        assert page.is_checked("#upright")
        lo, hi = _bounds(page, floor)
        assert abs(lo[1]) < TOL and abs(hi[1]) < TOL, (lo, hi)
        page.uncheck("#upright")
        page.wait_for_selector("#viewer[data-upright=false]")
        lo, hi = _bounds(page, floor)
        assert hi[1] - lo[1] > 0.5  # back in camera 1's frame, from a file written in the gravity world
        assert page.log.unexpected() == []


def test_the_form_asks_for_upright_files(page, real_pair_dir: Path) -> None:
    """ "3D files upright" in More options sends options.frame "gravity"; left alone, no frame is sent."""
    floor = _floor_node()
    with FakeApi(room=True) as api:
        for want in (False, True):
            page.goto(api.url + "/")
            page.wait_for_selector("body[data-ready=true]")
            page.set_input_files("#file-input", [str(real_pair_dir / "rgb" / f"000{k}.jpg") for k in (0, 1)])
            page.wait_for_selector("#k-table tbody tr")
            page.click("details > summary")
            page.set_checked("#want-zup", want)
            page.click("#submit")
            page.wait_for_selector("body[data-job-status=succeeded]")
            page.wait_for_selector("#viewer[data-state=ready]")
            job = list(api.jobs.values())[-1]
            assert job.options.get("frame") == ("gravity" if want else None)
            assert page.is_checked("#upright") == want  # a gravity-frame scene opens upright
            if want:
                lo, hi = _bounds(page, floor)
                assert abs(lo[1]) < TOL and abs(hi[1]) < TOL
        assert page.log.unexpected() == []


def test_a_glb_without_a_frame_disables_the_toggle(page) -> None:
    with FakeApi() as api:  # the fake's trimesh GLB: no frame extras
        _open_job(page, api, "camera")
        assert page.locator("#upright").is_disabled()
        assert page.get_attribute("#viewer", "data-upright") == "false"
        assert page.log.unexpected() == []
