"""The web page against a small fake API (tests/browser/fake_api.py): the page's own logic, in a real browser.

These need no model, Redis or worker, so they pin down the page's behaviour (auth field, intrinsics, the
multipart it sends, the viewer, overlays, errors) quickly; test_page_service.py runs the page against the
real `plana3r serve`.
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pytest
from browser_util import block_outside, canvas_stats
from fake_api import FakeApi
from PIL import Image

pytestmark = pytest.mark.browser
KEY = "test-key-0123456789abcdef"


def _pair(real_pair_dir: Path) -> list[str]:
    return [str(real_pair_dir / "rgb" / "0000.jpg"), str(real_pair_dir / "rgb" / "0001.jpg")]


def _open_with_pair(page, api, real_pair_dir: Path) -> None:
    """The page of the fake API, ready, with the real pair chosen and its intrinsics rows shown."""
    page.goto(api.url + "/")
    page.wait_for_selector("body[data-ready=true]")
    page.set_input_files("#file-input", _pair(real_pair_dir))
    page.wait_for_selector("#k-table tbody tr")


def test_full_flow_with_key(page, real_pair_dir: Path, artifacts_dir: Path) -> None:
    with FakeApi(api_key=KEY) as api:
        outside = block_outside(page, api.url)
        page.goto(api.url + "/")
        page.wait_for_selector("body[data-ready=true]")
        assert page.is_visible("#api-key"), "auth is on: the API key field must show"
        page.fill("#api-key", KEY)
        page.dispatch_event("#api-key", "change")

        page.set_input_files("#file-input", _pair(real_pair_dir))
        page.wait_for_selector("#k-table tbody tr")
        # no EXIF focal length in these frames: the fields stay empty, left to the server
        assert page.input_value("#k-table input[name=fx]") == ""
        assert "left to the server" in page.inner_text("#k-table .k-source")
        K = json.loads((real_pair_dir / "scene.json").read_text())["K"]
        for name, value in {"fx": K[0][0], "fy": K[1][1], "cx": K[0][2], "cy": K[1][2]}.items():
            page.fill(f"#k-table input[name={name}]", str(value))
        page.click("#submit")

        page.wait_for_selector("body[data-job-status=succeeded]")
        page.wait_for_selector("#viewer[data-state=ready]")
        page.wait_for_function(
            "[...document.querySelectorAll('#views img.overlay')].every(i => i.naturalWidth > 0)"
        )
        page.screenshot(path=str(artifacts_dir / "fake_result.png"), full_page=True)

        post = next(r for r in api.requests if r[0] == "POST")
        assert post[2]["Authorization"] == f"Bearer {KEY}"
        job = next(iter(api.jobs.values()))
        assert job.intrinsics == {"fx": 570.0, "fy": 570.0, "cx": 320.0, "cy": 240.0}
        assert job.options["model"] == "tiny" and "glb_textured" in job.options["outputs"]
        assert job.options["pose"] == "auto" and job.options["refine"] is False  # "More options" defaults

        stats = canvas_stats(page)
        assert stats["fraction"] > 0.05, stats  # the four planes cover a good part of the view
        assert stats["distinct_colours"] >= 4, stats
        overlays = page.eval_on_selector_all("#views img.overlay", "els => els.map(e => e.naturalWidth)")
        assert overlays == [160, 160]
        inputs = page.eval_on_selector_all("#views img.input", "els => els.map(e => e.naturalWidth)")
        assert inputs == [640, 640]
        pose = page.inner_text("#pose-table tbody")
        assert "0.250, 0.000, 0.050" in pose and "10.0" in pose and "0.255" in pose  # t, angle, baseline
        assert "photo matches (123 inliers)" in pose  # where the pose came from
        assert "4 planes" in page.inner_text("#plane-count")
        hrefs = page.eval_on_selector_all("#downloads a", "els => els.map(e => e.getAttribute('href'))")
        assert any(h.endswith("/scene.glb") for h in hrefs) and any(
            h.endswith("/primitives.ply") for h in hrefs
        )
        assert sum("/views/" in h for h in hrefs) == 8
        assert job.id in page.inner_text("#recent")

        # textured colours: the other GLB is loaded and the picture changes
        before = page.locator("#viewer").screenshot()
        page.check("input[name=colours][value=textured]")
        page.wait_for_selector("#viewer[data-colours=textured][data-state=ready]")
        assert page.locator("#viewer").screenshot() != before
        page.screenshot(path=str(artifacts_dir / "fake_result_textured.png"))
        # downloads carry the key too (fetched, then handed over as a blob)
        with page.expect_download() as dl:
            page.click("#downloads a[href$='/scene.glb']")
        assert Path(dl.value.path()).read_bytes()[:4] == b"glTF"

        assert outside == [], f"the page reached outside the server: {outside}"
        # the only console errors: the 401s of the auth probe and job list before the key was entered
        assert page.log.unexpected(allowed=("status of 401",)) == []


def test_bad_image_shows_problem_detail(
    page, real_pair_dir: Path, artifacts_dir: Path, tmp_path: Path
) -> None:
    bad = tmp_path / "broken.jpg"
    bad.write_bytes(b"\xff\xd8\xff\xe0 this is not really a JPEG")
    with FakeApi() as api:
        page.goto(api.url + "/")
        page.wait_for_selector("body[data-ready=true]")
        assert not page.is_visible("#api-key"), "auth is off: no key field"
        page.set_input_files("#file-input", [_pair(real_pair_dir)[0], str(bad)])
        page.wait_for_selector("#file-list li:nth-child(2)")
        assert "cannot read" in page.inner_text("#file-list")
        page.click("#submit")
        page.wait_for_selector("#error:not([hidden])")
        text = page.inner_text("#error")
        page.screenshot(path=str(artifacts_dir / "fake_bad_image.png"))
        assert "not a readable JPEG" in text and "(photo 2: broken.jpg)" in text
        assert api.jobs == {}


def test_fov_model_sends_no_intrinsics(page, real_pair_dir: Path) -> None:
    with FakeApi() as api:
        _open_with_pair(page, api, real_pair_dir)
        assert "a prior" in page.inner_text("#k-table .k-source")  # tiny: EXIF, else the prior
        page.select_option("#model", "plana3r-v2")
        assert "the model's field of view" in page.inner_text("#k-table .k-source")
        assert page.input_value("#k-table input[name=fx]") == ""
        page.click("#submit")
        page.wait_for_selector("body[data-job-status=succeeded]")
        job = next(iter(api.jobs.values()))
        assert job.intrinsics is None and job.options["model"] == "plana3r-v2"


def test_client_side_checks(page, real_pair_dir: Path) -> None:
    with FakeApi() as api:
        page.goto(api.url + "/")
        page.wait_for_selector("body[data-ready=true]")
        page.click("#submit")
        assert "at least one photo" in page.inner_text("#error")
        page.set_input_files("#file-input", _pair(real_pair_dir))
        page.wait_for_selector("#k-table tbody tr")
        page.uncheck("#k-shared")
        assert page.locator("#k-table tbody tr").count() == 2
        page.fill("#k-table tbody tr:nth-child(2) input[name=fy]", "500")  # one of four: not usable
        page.click("#submit")
        assert "photo 2" in page.inner_text("#error") and "leave all four empty" in page.inner_text("#error")
        assert not any(r[0] == "POST" for r in api.requests)


STAGE_RECORDER = """() => {
  window.stagesSeen = [];
  new MutationObserver(() => window.stagesSeen.push(document.getElementById('stage').textContent))
    .observe(document.getElementById('stage'), { childList: true, characterData: true, subtree: true });
}"""

DROP_FILES = """async ([names, blobs]) => {
  const dt = new DataTransfer();
  names.forEach((name, i) => {
    const bytes = Uint8Array.from(atob(blobs[i]), (c) => c.charCodeAt(0));
    dt.items.add(new File([bytes], name, { type: 'image/jpeg' }));
  });
  const zone = document.getElementById('drop-zone');
  for (const type of ['dragenter', 'dragover', 'drop']) {
    zone.dispatchEvent(new DragEvent(type, { dataTransfer: dt, bubbles: true, cancelable: true }));
  }
}"""


def test_drag_and_drop_progress_and_reopen(page, real_pair_dir: Path) -> None:
    import base64

    with FakeApi() as api:
        page.goto(api.url + "/")
        page.wait_for_selector("body[data-ready=true]")
        paths = [Path(p) for p in _pair(real_pair_dir)]
        blobs = [base64.b64encode(p.read_bytes()).decode() for p in paths]
        page.evaluate(DROP_FILES, [[p.name for p in paths], blobs])
        page.wait_for_selector("#file-list li:nth-child(2)")
        assert "640×480" in page.inner_text("#file-list")
        page.evaluate(STAGE_RECORDER)
        page.click("#submit")
        page.wait_for_selector("body[data-job-status=succeeded]")
        seen = page.evaluate("window.stagesSeen")
        for words in (
            "Encoding the photos",
            "Predicting planar primitives",
            "Merging primitives into planes",
            "Writing the 3D scene and images",
            "Done — 100 %",
        ):
            assert any(words in s for s in seen), (words, seen)
        job = next(iter(api.jobs.values()))
        assert job.n_images == 2 and job.intrinsics is None  # nothing typed: the server decides

        # a reload reopens the job from the address; so does a click in the recent-jobs list
        assert page.url.endswith(f"#job={job.id}")
        page.reload()
        page.wait_for_selector("#viewer[data-state=ready]")
        assert "View 2" in page.inner_text("#views")
        page.goto(api.url + "/")
        page.wait_for_selector(f"#recent a[href='#job={job.id}']")
        page.click(f"#recent a[href='#job={job.id}']")
        page.wait_for_selector("#viewer[data-state=ready]")
        assert page.locator("#views img.overlay").count() == 2
        assert page.log.unexpected() == []


def test_failed_job_shows_its_problem(page, real_pair_dir: Path, artifacts_dir: Path) -> None:
    with FakeApi(fail_stage="merge") as api:
        _open_with_pair(page, api, real_pair_dir)
        page.click("#submit")
        page.wait_for_selector("body[data-job-status=failed]")
        page.screenshot(path=str(artifacts_dir / "fake_failed_job.png"))
        assert "Reconstruction failed: the merge stage failed: no planes could be fitted" in page.inner_text(
            "#error"
        )
        assert page.inner_text("#stage").startswith("Failed")
        assert page.is_hidden("#result-panel") and page.is_hidden("#cancel")
        assert "failed" in page.inner_text("#recent")


def test_exif_portrait_jpeg_prefills_upright_k(page, tmp_path: Path) -> None:
    """A portrait phone photo stored landscape (EXIF orientation 6) with its 35 mm-equivalent focal length:
    the page shows it upright (480 x 640), prefills K from the EXIF exactly as the server computes it
    (`plana3r_core.inputs.photo`), says so, and sends the untouched row as null (the server reads the EXIF);
    a typed number is sent as given."""
    from PIL import Image

    from plana3r_core.inputs.photo import EXIF_IFD, FOCAL_35MM, load_photo, photo_intrinsics

    paths = []
    for i in range(2):
        img = Image.new("RGB", (640, 480), (40 * i, 120, 200))
        exif = Image.Exif()
        exif[0x0112] = 6  # rotate 90 degrees clockwise for display
        exif.get_ifd(EXIF_IFD)[FOCAL_35MM] = 26
        paths.append(tmp_path / f"portrait_{i}.jpg")
        img.save(paths[-1], format="JPEG", exif=exif.tobytes())
    K, source = photo_intrinsics(load_photo(paths[0]), None)
    assert source == "exif"
    with FakeApi() as api:
        page.goto(api.url + "/")
        page.wait_for_selector("body[data-ready=true]")
        page.set_input_files("#file-input", [str(p) for p in paths])
        page.wait_for_selector("#file-list li:nth-child(2)")
        assert "480×640 (upright" in page.inner_text("#file-list")
        for name, value in {"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2]}.items():
            assert float(page.input_value(f"#k-table input[name={name}]")) == pytest.approx(value, abs=0.01)
        assert "EXIF: 26 mm" in page.inner_text("#k-table .k-source")
        page.click("#submit")
        page.wait_for_selector("body[data-job-status=succeeded]")
        job = next(iter(api.jobs.values()))
        assert job.sizes == [(480, 640), (480, 640)]  # what the server uses: EXIF orientation applied
        assert job.intrinsics is None  # untouched EXIF prefill: the server reads the same EXIF

        page.fill("#k-table input[name=fx]", "400")
        assert page.inner_text("#k-table .k-source") == "typed"
        page.click("#submit")
        for _ in range(100):
            if len(api.jobs) == 2:
                break
            page.wait_for_timeout(100)
        jobs = list(api.jobs.values())
        assert (
            len(jobs) == 2
            and jobs[1].intrinsics["fx"] == 400
            and jobs[1].intrinsics["cy"] == pytest.approx(319.5)
        )


def test_cancel_a_running_job(page, real_pair_dir: Path) -> None:
    with FakeApi() as api:
        _open_with_pair(page, api, real_pair_dir)
        page.click("#submit")
        page.wait_for_selector("body[data-job-status=running]")
        page.wait_for_selector("#recent li.status-running")  # the list follows the job's status
        page.click("#cancel")
        page.wait_for_selector("body[data-job-status=canceled]")
        assert any(r[0] == "DELETE" for r in api.requests)
        assert page.inner_text("#stage").startswith("Canceled")
        assert page.is_hidden("#result-panel") and page.is_hidden("#cancel")


def _mark_two_points(page, distance: str) -> None:
    """Known scale (the pair chosen): photo 1, two clicks on the drawn photo, a distance."""
    page.check("input[name=scale-kind][value=distance]")
    page.wait_for_selector("#scale-canvas:not([hidden])")
    box = page.locator("#scale-canvas").bounding_box()
    assert box["width"] == pytest.approx(480, abs=1)  # photo 1 (640 px wide) drawn at 480 px
    page.mouse.click(box["x"] + 60, box["y"] + 90)
    page.mouse.click(box["x"] + 420, box["y"] + 300)
    page.wait_for_selector("#scale-canvas[data-points='2']")
    page.fill("#scale-distance", distance)


def test_known_distance_two_clicks_and_a_number(page, real_pair_dir: Path, artifacts_dir: Path) -> None:
    with FakeApi() as api:
        _open_with_pair(page, api, real_pair_dir)
        _mark_two_points(page, "1.25")
        # the two points are drawn on the photo (yellow markers and the line between them)
        png = page.locator("#scale-canvas").screenshot()
        rgb = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
        yellow = (rgb[..., 0] > 230) & (rgb[..., 1] > 190) & (rgb[..., 2] < 60)
        assert (
            yellow[80:100, 50:70].any()
            and yellow[290:310, 410:430].any()
            and yellow[195, 240 - 8 : 240 + 8].any()
        )
        assert "point 1 at (79." in page.inner_text("#scale-points")
        page.locator("#known-scale").screenshot(path=str(artifacts_dir / "known_scale_points.png"))
        page.click("#submit")
        page.wait_for_selector("body[data-job-status=succeeded]")
        page.wait_for_selector("#scale-line[data-source=known_distance]")
        job = next(iter(api.jobs.values()))
        kd = job.options["scale"]["known_distance"]
        # canvas pixel (60, 90) of a 480 px wide drawing of a 640 px photo -> photo pixel 60 * 4/3 - 0.5
        assert kd["view"] == 0 and kd["distance_m"] == 1.25, kd  # (mouse clicks land on whole CSS pixels)
        assert kd["p"] == pytest.approx([79.5, 119.5], abs=1.0) and kd["q"] == pytest.approx(
            [559.5, 399.5], abs=1.0
        )
        assert "the distance you marked" in page.inner_text("#scale-line")
        assert page.is_hidden("#scale-warning")
        page.screenshot(path=str(artifacts_dir / "known_scale_result.png"), full_page=True)
        assert page.log.unexpected() == []


def _stored_rotated(real_pair_dir: Path, out: Path) -> list[str]:
    """The real pair as a portrait phone photo stored landscape: the 640 x 480 pixels untouched, EXIF
    orientation 6 (rotate 90 degrees clockwise for display), so the upright photo is 480 x 640."""
    paths = []
    for name in ("0000.jpg", "0001.jpg"):
        with Image.open(real_pair_dir / "rgb" / name) as im:
            exif = Image.Exif()
            exif[0x0112] = 6
            paths.append(str(out / name))
            im.save(paths[-1], format="JPEG", quality=95, exif=exif.tobytes())
    return paths


def test_known_distance_on_a_photo_stored_rotated(page, real_pair_dir: Path, tmp_path: Path) -> None:
    """Photo 1 stored rotated (EXIF orientation 6): the page draws it upright, as the person sees it, and the
    two clicks are sent in pixels of that upright photo (docs/api.md "Orientation"): a point lower than the
    stored photo's height is accepted, where the server checks it."""
    from PIL import ImageOps

    paths = _stored_rotated(real_pair_dir, tmp_path)
    with Image.open(paths[0]) as im:
        upright = np.asarray(ImageOps.exif_transpose(im).convert("RGB")).astype(int)
    assert upright.shape == (640, 480, 3)
    with FakeApi() as api:
        page.goto(api.url + "/")
        page.wait_for_selector("body[data-ready=true]")
        page.set_input_files("#file-input", paths)
        page.wait_for_selector("#k-table tbody tr")
        page.check("input[name=scale-kind][value=distance]")
        page.wait_for_selector("#scale-canvas:not([hidden])")
        box = page.locator("#scale-canvas").bounding_box()
        assert (box["width"], box["height"]) == (pytest.approx(480, abs=1), pytest.approx(640, abs=1))
        drawn = np.asarray(Image.open(io.BytesIO(page.locator("#scale-canvas").screenshot())).convert("RGB"))
        drawn = drawn.astype(int)[:640, :480]
        stretched = np.asarray(Image.open(paths[0]).convert("RGB").resize((480, 640))).astype(int)
        assert np.abs(drawn - upright).mean() < 8 < np.abs(drawn - stretched).mean()  # drawn upright
        canvas = page.locator("#scale-canvas")  # 640 px high: a click scrolls it into view first
        canvas.click(position={"x": 60, "y": 90})
        canvas.click(position={"x": 420, "y": 560})
        page.wait_for_selector("#scale-canvas[data-points='2']")
        assert "px of photo 1 (upright)" in page.inner_text("#scale-points")
        page.fill("#scale-distance", "0.9")
        page.click("#submit")
        page.wait_for_selector("body[data-job-status=succeeded]")
        job = next(iter(api.jobs.values()))
        assert job.sizes == [(480, 640), (480, 640)]
        kd = job.options["scale"]["known_distance"]
        # drawn at the upright photo's own size (480 px wide): canvas pixel (x, y) -> (x - 0.5, y - 0.5)
        assert kd["p"] == pytest.approx([59.5, 89.5], abs=1.0), kd
        assert kd["q"] == pytest.approx([419.5, 559.5], abs=1.0), kd  # y > 480: upright pixels
        assert page.log.unexpected() == []


def test_known_scale_warning_and_bad_input_shown(page, real_pair_dir: Path) -> None:
    with FakeApi() as api:
        _open_with_pair(page, api, real_pair_dir)
        _mark_two_points(page, "")
        page.click("#submit")
        page.wait_for_selector("#error:not([hidden])")
        assert "distance between the two points in metres" in page.inner_text("#error")
        assert not api.jobs  # nothing was sent
        page.fill("#scale-distance", "13")
        page.click("#submit")
        page.wait_for_selector("body[data-job-status=succeeded]")
        page.wait_for_selector("#scale-warning:not([hidden])")
        assert "falls on no plane" in page.inner_text("#scale-warning")
        assert page.get_attribute("#scale-line", "data-source") == "network"


def test_baseline_and_poses_file_are_sent(page, real_pair_dir: Path, tmp_path: Path) -> None:
    poses = tmp_path / "poses.json"
    eye = np.eye(4).tolist()
    poses.write_text(json.dumps({"poses": [eye, eye], "convention": "arkit"}))
    with FakeApi() as api:
        _open_with_pair(page, api, real_pair_dir)
        page.check("input[name=scale-kind][value=baseline]")
        page.fill("#scale-baseline", "0.4")
        page.click("#submit")
        page.wait_for_selector("#scale-line[data-source=baseline]")
        page.check("input[name=scale-kind][value=poses]")
        page.set_input_files("#scale-poses", str(poses))
        page.wait_for_function("document.getElementById('poses-info').textContent.includes('2 poses')")
        page.click("#submit")
        page.wait_for_selector("#scale-line[data-source=poses]")
        sent = [j.options.get("scale") for j in api.jobs.values()]
        assert {"baseline_m": 0.4} in sent and {"poses": [eye, eye], "convention": "arkit"} in sent


def test_export_boxes_ask_for_the_exports_and_list_their_downloads(
    page, real_pair_dir: Path, artifacts_dir: Path
) -> None:
    with FakeApi() as api:
        _open_with_pair(page, api, real_pair_dir)
        page.click("details summary")  # "More options"
        for name in ("colmap", "usdz"):
            page.check(f"#want-{name}")
        page.locator("form").screenshot(path=str(artifacts_dir / "fake_export_boxes.png"))
        page.click("#submit")
        page.wait_for_selector("body[data-job-status=succeeded]")
        job = next(iter(api.jobs.values()))
        outputs = job.options["outputs"]
        assert "colmap" in outputs and "usdz" in outputs
        assert "nerfstudio" not in outputs and "pointcloud" not in outputs
        page.wait_for_selector("#downloads a[href$='/colmap.zip']")
        hrefs = page.eval_on_selector_all("#downloads a", "els => els.map(e => e.getAttribute('href'))")
        assert any(h.endswith("/scene.usdz") for h in hrefs)
        assert not any(h.endswith("/nerfstudio.zip") for h in hrefs)
        with page.expect_download() as dl:
            page.click("#downloads a[href$='/colmap.zip']")
        assert Path(dl.value.path()).read_bytes() == b"fake colmap.zip"
