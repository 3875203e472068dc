"""The web page against a real `plana3r serve` (private Redis, a real worker with the embedded `tiny` model).

A real indoor pair (TUM RGB-D via DeMoN), written as a phone writes its photos (EXIF with the 35 mm-equivalent
focal length of the true K), is uploaded through the page with nothing typed; the test waits for success
and checks what a person would look at: the 3D canvas drew the planes, the overlays
loaded, the pose is printed. A corrupt upload must show the server's problem detail.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from browser_util import block_outside, canvas_stats
from live_server import LiveServer, live_server

pytestmark = [pytest.mark.browser, pytest.mark.slow]
KEY = "browser-test-key-5f2a9c41d7e8"
JOB_TIMEOUT_MS = 420_000  # a CPU worker on 2 shared cores


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    with live_server(tmp_path_factory.mktemp("serve"), api_key=KEY) as s:
        yield s


def _open(page, server: LiveServer) -> None:
    page.goto(server.url + "/")
    page.wait_for_selector("body[data-ready=true]")
    assert page.is_visible("#api-key"), "auth is on: the key field must show"
    page.fill("#api-key", KEY)
    page.dispatch_event("#api-key", "change")


def _phone_photos(real_pair_dir: Path, out: Path) -> list[str]:
    """The pair with EXIF FocalLengthIn35mmFilm from its true K (as a phone writes it: whole millimetres)."""
    from PIL import Image

    from plana3r_core.inputs.photo import EXIF_IFD, FOCAL_35MM, FULL_FRAME_DIAGONAL_MM

    K = json.loads((real_pair_dir / "scene.json").read_text())["K"]
    paths = []
    for name in ("0000.jpg", "0001.jpg"):
        with Image.open(real_pair_dir / "rgb" / name) as im:
            exif = Image.Exif()
            exif.get_ifd(EXIF_IFD)[FOCAL_35MM] = round(K[0][0] * FULL_FRAME_DIAGONAL_MM / 800)  # 640 x 480
            paths.append(str(out / name))
            im.save(paths[-1], format="JPEG", quality=95, exif=exif.tobytes())
    return paths


def _exif_k(path: str) -> list[float]:
    """fx, fy, cx, cy of a photo from its FocalLengthIn35mmFilm (tag 0xA405 of the EXIF IFD 0x8769) on the
    diagonal: f = f35 x diagonal / 43.27 mm, the centre of the pixel grid."""
    from PIL import Image

    with Image.open(path) as im:
        f35 = im.getexif().get_ifd(0x8769)[0xA405]
        w, h = im.size
    f = f35 * (w * w + h * h) ** 0.5 / 43.27
    return [f, f, (w - 1) / 2, (h - 1) / 2]


def test_real_pair_end_to_end(
    page, server: LiveServer, real_pair_dir: Path, artifacts_dir: Path, tmp_path: Path
) -> None:
    """Two phone photos and no typing: the page prefills K from EXIF, the job succeeds, the result says so."""
    outside = block_outside(page, server.url)
    _open(page, server)
    photos = _phone_photos(real_pair_dir, tmp_path)
    page.set_input_files("#file-input", photos)
    page.wait_for_selector("#k-table tbody tr")
    assert "EXIF" in page.inner_text("#k-table .k-source")
    js = "rows => rows.map(t => ['fx', 'fy', 'cx', 'cy'].map(n => +t.querySelector(`[name=${n}]`).value))"
    prefilled = page.eval_on_selector_all("#k-table tbody tr", js)
    want = [_exif_k(path) for path in photos]  # from each file's own EXIF tag, read back here
    assert want[0] == want[1] and len(prefilled) >= 1  # one row for photos of one size and camera
    for got in prefilled:
        assert got == pytest.approx(want[0], abs=0.01), (got, want[0])
    page.click("#submit")
    page.wait_for_selector("body[data-job-status=running], body[data-job-status=succeeded]", timeout=60_000)
    page.screenshot(path=str(artifacts_dir / "service_progress.png"))
    try:
        page.wait_for_selector(
            "body[data-job-status=succeeded], body[data-job-status=failed]", timeout=JOB_TIMEOUT_MS
        )
    finally:
        page.screenshot(path=str(artifacts_dir / "service_result.png"), full_page=True)
    status = page.get_attribute("body", "data-job-status")
    assert status == "succeeded", f"{page.inner_text('#error')}\n{server.log_tail()}"

    page.wait_for_selector("#viewer[data-state=ready]", timeout=60_000)
    page.wait_for_function(
        "[...document.querySelectorAll('#views img.overlay')].length === 2 &&"
        " [...document.querySelectorAll('#views img.overlay')].every(i => i.complete && i.naturalWidth > 0)"
    )
    page.screenshot(path=str(artifacts_dir / "service_result.png"), full_page=True)
    page.locator("#viewer").screenshot(path=str(artifacts_dir / "service_canvas.png"))

    stats = canvas_stats(page)
    assert stats["fraction"] > 0.01, f"the 3D view drew (almost) nothing: {stats}"
    assert int(page.get_attribute("#viewer", "data-meshes")) >= 1
    overlays = page.eval_on_selector_all("#views img.overlay", "els => els.map(e => e.naturalWidth)")
    assert overlays == [640, 640], overlays  # overlays come back at the uploaded resolution

    pose = page.inner_text("#pose-table tbody")
    cells = pose.split("\t")
    assert cells[0].strip() == "2 → 1", pose
    t = [float(v) for v in cells[1].split(",")]
    rotation, baseline = float(cells[2]), float(cells[3])
    assert (
        len(t) == 3
        and 0 <= rotation <= 180
        and baseline == pytest.approx(sum(v * v for v in t) ** 0.5, abs=2e-3)
    )
    assert "plane" in page.inner_text("#plane-count")
    hrefs = page.eval_on_selector_all("#downloads a", "els => els.map(e => e.getAttribute('href'))")
    assert any(h.endswith("/scene.glb") for h in hrefs) and any(h.endswith("/result") for h in hrefs)
    job_id = page.evaluate("location.hash").split("=")[-1]
    result = page.evaluate(
        "async ([id, key]) => (await fetch(`/v1/jobs/${id}/result`,"
        " {headers: {Authorization: `Bearer ${key}`}})).json()",
        [job_id, KEY],
    )
    assert [v["intrinsics_source"] for v in result["views"]] == ["exif", "exif"]
    for v, k in zip(result["views"], want, strict=True):  # the worker's K is the file's EXIF K too
        assert [v["K"][0][0], v["K"][1][1], v["K"][0][2], v["K"][1][2]] == pytest.approx(k, abs=0.01)
    assert page.inner_text("#views").count("K from EXIF") == 2  # each view's caption says where K came from
    assert outside == [], f"the page reached outside the server: {outside}"
    assert page.log.unexpected(allowed=("status of 401",)) == []


def test_corrupt_file_shows_problem_detail(
    page, server: LiveServer, real_pair_dir: Path, artifacts_dir: Path, tmp_path: Path
) -> None:
    bad = tmp_path / "corrupt.jpg"
    bad.write_bytes(b"\xff\xd8\xff\xe0\x00\x10JFIF\x00" + bytes(range(256)) * 4)  # a JPEG header, then junk
    _open(page, server)
    page.set_input_files("#file-input", [str(real_pair_dir / "rgb" / "0000.jpg"), str(bad)])
    page.wait_for_selector("#file-list li:nth-child(2)")
    page.click("#submit")
    page.wait_for_selector("#error:not([hidden])")
    page.screenshot(path=str(artifacts_dir / "service_corrupt.png"))
    text = page.inner_text("#error")
    assert "damaged JPEG" in text or "cannot be decoded" in text, text
    assert "corrupt.jpg" in text, text
    assert page.get_attribute("body", "data-job-status") is None  # no job was created


def _submit_known_distance(page, server: LiveServer, metres: str) -> dict:
    """Type the distance between the two clicked points, submit, wait for the job to succeed and for the page
    to show its scale line; returns the job's result.json from the API."""
    import httpx

    page.fill("#scale-distance", metres)
    page.click("#submit")
    page.wait_for_selector(
        "body[data-job-status=succeeded], body[data-job-status=failed]", timeout=JOB_TIMEOUT_MS
    )
    assert page.get_attribute("body", "data-job-status") == "succeeded", server.log_tail()
    page.wait_for_selector("#scale-line[data-source]")
    job_id = page.evaluate("new URLSearchParams(location.hash.slice(1)).get('job')")
    r = httpx.get(f"{server.url}/v1/jobs/{job_id}/result", headers={"Authorization": f"Bearer {KEY}"})
    return r.json()


def test_known_distance_on_the_real_service(page, server: LiveServer, real_pair_dir: Path) -> None:
    """Two clicks on photo 1 plus a number: the real job's result.json says scale_source known_distance."""

    _open(page, server)
    page.set_input_files("#file-input", [str(real_pair_dir / "rgb" / n) for n in ("0000.jpg", "0001.jpg")])
    page.wait_for_selector("#k-table tbody tr")
    K = json.loads((real_pair_dir / "scene.json").read_text())["K"]
    for name, value in {"fx": K[0][0], "fy": K[1][1], "cx": K[0][2], "cy": K[1][2]}.items():
        page.fill(f"#k-table input[name={name}]", str(value))
    page.check("input[name=scale-kind][value=distance]")
    page.wait_for_selector("#scale-canvas:not([hidden])")
    box = page.locator("#scale-canvas").bounding_box()
    page.mouse.click(box["x"] + 0.3 * box["width"], box["y"] + 0.5 * box["height"])
    page.mouse.click(box["x"] + 0.7 * box["width"], box["y"] + 0.5 * box["height"])
    result = _submit_known_distance(page, server, "0.8")
    assert result["scale_source"] == "known_distance", result.get("scale_warning")
    assert result["scale"]["hint_m"] == 0.8 and result["scale"]["ratio"] > 0
    assert page.get_attribute("#scale-line", "data-source") == "known_distance"


def test_known_distance_on_a_photo_stored_rotated(
    page, server: LiveServer, real_pair_dir: Path, tmp_path: Path
) -> None:
    """A portrait phone photo stored landscape (EXIF orientation 6): the two clicks land on the upright photo
    the page draws, the job's scale comes from them, and each 3D point lies on the ray of its upright pixel
    (it projects back there through view 1's K): page, API check and worker use one orientation."""
    from PIL import Image

    paths = []
    for name in ("0000.jpg", "0001.jpg"):  # stored pixels untouched: the upright photo is them turned 90° cw
        with Image.open(real_pair_dir / "rgb" / name) as im:
            exif = Image.Exif()
            exif[0x0112] = 6
            paths.append(str(tmp_path / name))
            im.save(paths[-1], format="JPEG", quality=95, exif=exif.tobytes())
    K = np.asarray(json.loads((real_pair_dir / "scene.json").read_text())["K"], float)
    # upright pixel (x, y) = (479 - stored y, stored x): fx and fy swap, cx = 479 - stored cy, cy = stored cx
    K_up = {"fx": K[1, 1], "fy": K[0, 0], "cx": 479 - K[1, 2], "cy": K[0, 2]}
    _open(page, server)
    page.set_input_files("#file-input", paths)
    page.wait_for_selector("#k-table tbody tr")
    assert "480×640 (upright" in page.inner_text("#file-list")
    for name, value in K_up.items():
        page.fill(f"#k-table input[name={name}]", str(value))
    page.check("input[name=scale-kind][value=distance]")
    page.wait_for_selector("#scale-canvas:not([hidden])")
    canvas = page.locator("#scale-canvas")  # the upright photo at its own size, 480 x 640
    clicks = [(240, 192), (240, 448)]  # the scene points of test_known_distance_on_the_real_service
    for x, y in clicks:
        canvas.click(position={"x": x, "y": y})
    page.wait_for_selector("#scale-canvas[data-points='2']")
    result = _submit_known_distance(page, server, "0.8")
    assert result["scale_source"] == "known_distance", result.get("scale_warning")
    assert page.get_attribute("#scale-line", "data-source") == "known_distance"
    view = result["views"][0]
    assert (view["width"], view["height"]) == (480, 640)
    K_used = np.asarray(view["K"], float)
    points = np.asarray(result["scale"]["points_m"], float)
    assert np.linalg.norm(points[0] - points[1]) == pytest.approx(0.8, rel=1e-6)
    for X, (x, y) in zip(points, clicks, strict=True):
        assert X[2] > 0
        u, v = (K_used @ X)[:2] / X[2]
        assert (u, v) == (pytest.approx(x - 0.5, abs=2.0), pytest.approx(y - 0.5, abs=2.0)), (X, u, v)
