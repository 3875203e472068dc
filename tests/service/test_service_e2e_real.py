"""End to end with the real pipeline: the `tiny` model and the compiled extension in a real worker process,
a real Redis, the API, and a real indoor pair from the fixture tests/data/real."""

from __future__ import annotations

import importlib.util
import json
import time

import numpy as np
import pytest
from conftest import AUTH_A, KEY_A, KEY_B, make_settings
from fastapi.testclient import TestClient
from svc_helpers import REPO, real_pair_upload, service_env, start_worker, stop_procs, wait_workers

from service.app import create_app

pytestmark = pytest.mark.slow


def _glb_validation():
    spec = importlib.util.spec_from_file_location(
        "glb_validation", REPO / "tests" / "planes" / "glb_validation.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_real_pair_end_to_end(redis_srv, data_dir, rconn, tmp_path, real_pair_dir):
    rconn.flushdb()
    env = service_env(redis_srv.url, data_dir, PLANA3R_API_KEYS=f"{KEY_A},{KEY_B}")
    env.pop("PLANA3R_PIPELINE")  # the default: the real backend
    log = tmp_path / "worker.log"
    worker = start_worker(env, log)
    try:
        wait_workers(rconn, 1, timeout=600)  # the first start may compile the extension (about a minute)
        info = next(rconn.hgetall(k) for k in rconn.scan_iter(match="plana3r:worker:*"))
        assert info["backend"] == "real" and info["ext_loaded"] == "1" and "source_hash" in info["ext"]
        intr, files = real_pair_upload(real_pair_dir)
        with TestClient(create_app(make_settings(redis_srv, data_dir))) as c:
            assert c.get("/readyz").json()["ready"] is True
            r = c.post("/v1/jobs", files=files, data={"intrinsics": json.dumps(intr)}, headers=AUTH_A)
            assert r.status_code == 202, r.text
            url = r.headers["location"]
            deadline = time.time() + 600
            stages = []
            while True:
                body = c.get(url, headers=AUTH_A).json()
                if not stages or stages[-1] != body["progress"]["stage"]:
                    stages.append(body["progress"]["stage"])
                if body["status"] in ("succeeded", "failed", "canceled"):
                    break
                assert time.time() < deadline, (body, log.read_text()[-3000:])
                time.sleep(0.25)
            assert body["status"] == "succeeded", (body, log.read_text()[-4000:])
            assert "export" in stages or "done" in stages
            result = c.get(body["links"]["result"], headers=AUTH_A).json()
            assert len(result["views"]) == 2
            T = np.array(result["views"][1]["T_1_from_k"])
            assert T.shape == (4, 4) and np.allclose(T[3], [0, 0, 0, 1]) and np.all(np.isfinite(T))
            assert np.allclose(np.array(result["views"][0]["T_1_from_k"]), np.eye(4), atol=1e-6)
            assert isinstance(result["planes"], list)
            assert result["views"][0]["width"] == 640 and result["views"][0]["height"] == 480
            glb = c.get(body["links"]["scene_glb"], headers=AUTH_A)
            assert glb.status_code == 200 and glb.headers["content-type"] == "model/gltf-binary"
            path = tmp_path / "scene.glb"
            path.write_bytes(glb.content)
            gv = _glb_validation()
            report = gv.validate(path)
            assert gv.errors(report) == [], report["issues"]["messages"][:5]
            depth = c.get(body["links"]["views"][1]["depth"], headers=AUTH_A)
            assert depth.status_code == 200 and depth.content[:4] == b"\x89PNG"
            assert c.get(url, headers={"Authorization": f"Bearer {KEY_B}"}).status_code == 404
    finally:
        stop_procs([worker])


def test_portrait_photo_gives_the_same_poses_from_the_cli_and_the_api(
    redis_srv, data_dir, rconn, tmp_path, real_pair_dir
):
    """One orientation rule everywhere: the real pair stored as phones store a portrait photo (landscape
    pixels, EXIF orientation 6) with its 35 mm-equivalent focal length and no intrinsics: `plana3r
    reconstruct` and the service (real worker, stored upload bytes) give the same upright views, the same
    K from EXIF and the same poses."""
    import subprocess
    import sys

    from PIL import Image
    from svc_helpers import exif_photo

    rconn.flushdb()
    photos = []
    for k, p in enumerate(sorted((real_pair_dir / "rgb").iterdir())):
        with Image.open(p) as im:
            photos.append(tmp_path / f"portrait{k}.jpg")
            photos[-1].write_bytes(exif_photo(np.asarray(im.convert("RGB")), orientation=6, focal_35mm=28))
    env = service_env(redis_srv.url, data_dir, PLANA3R_API_KEYS=f"{KEY_A},{KEY_B}")
    env.pop("PLANA3R_PIPELINE")  # the real backend
    cli_out = tmp_path / "cli"
    cmd = [sys.executable, "-m", "plana3r_cli", "reconstruct", *map(str, photos), "--out", str(cli_out)]
    p = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stderr[-3000:]
    assert "(exif)" in p.stdout, p.stdout
    cli = json.loads((cli_out / "result.json").read_text())
    log = tmp_path / "worker.log"
    worker = start_worker(env, log)
    try:
        wait_workers(rconn, 1, timeout=600)
        files = [("images", (ph.name, ph.read_bytes(), "image/jpeg")) for ph in photos]
        with TestClient(create_app(make_settings(redis_srv, data_dir))) as c:
            r = c.post("/v1/jobs", files=files, headers=AUTH_A)  # no intrinsics
            assert r.status_code == 202, r.text
            url, deadline = r.headers["location"], time.time() + 900
            while (body := c.get(url, headers=AUTH_A).json())["status"] not in ("succeeded", "failed"):
                assert time.time() < deadline, log.read_text()[-3000:]
                time.sleep(0.5)
            assert body["status"] == "succeeded", (body, log.read_text()[-4000:])
            api = c.get(body["links"]["result"], headers=AUTH_A).json()
    finally:
        stop_procs([worker])
    for a, b in zip(cli["views"], api["views"], strict=True):
        assert (a["width"], a["height"]) == (b["width"], b["height"]) == (480, 640)  # upright portrait
        assert a["intrinsics_source"] == b["intrinsics_source"] == "exif"
        np.testing.assert_allclose(a["K"], b["K"], rtol=1e-9)
        assert a["K"][0][0] == pytest.approx(28 * 800 / 43.27, rel=1e-6)
        np.testing.assert_allclose(a["T_1_from_k"], b["T_1_from_k"], atol=1e-4)
    assert cli["views"][1]["twoview"]["pose_source"] == api["views"][1]["twoview"]["pose_source"]
