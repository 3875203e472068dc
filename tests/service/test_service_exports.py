"""The exports for other tools through the service: a real worker (tiny model, compiled extension), a real
Redis and the API; a job asking for colmap, nerfstudio, pointcloud and usdz links each file, and each
downloads and opens in its tool's reader."""

from __future__ import annotations

import io
import json
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
from conftest import AUTH_A, KEY_A, KEY_B, make_settings
from fastapi.testclient import TestClient
from svc_helpers import real_pair_upload, service_env, start_worker, stop_procs, wait_workers

from service.app import create_app

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "planes"))  # tests/planes/export_checks.py
from export_checks import check_nerfstudio, check_no_file_is_empty, check_point_cloud

pytestmark = pytest.mark.slow

EXPORTS = {
    "colmap_zip": ("colmap.zip", "application/zip"),
    "nerfstudio_zip": ("nerfstudio.zip", "application/zip"),
    "pointcloud_ply": ("pointcloud.ply", "application/octet-stream"),
    "scene_usdz": ("scene.usdz", "model/vnd.usdz+zip"),
}


def _wait(c: TestClient, url: str, log) -> dict:
    deadline = time.time() + 600
    while True:
        body = c.get(url, headers=AUTH_A).json()
        if body["status"] in ("succeeded", "failed", "canceled"):
            return body
        assert time.time() < deadline, (body, log.read_text()[-3000:])
        time.sleep(0.25)


def test_job_with_every_export_links_and_serves_them(redis_srv, data_dir, rconn, tmp_path, real_pair_dir):
    import pycolmap
    from pxr import Usd

    rconn.flushdb()
    env = service_env(redis_srv.url, data_dir, PLANA3R_API_KEYS=f"{KEY_A},{KEY_B}")
    env.pop("PLANA3R_PIPELINE")  # the real backend
    log = tmp_path / "worker.log"
    worker = start_worker(env, log)
    try:
        wait_workers(rconn, 1, timeout=600)
        intr, files = real_pair_upload(real_pair_dir)
        options = {"outputs": ["json", "glb_textured", "colmap", "nerfstudio", "pointcloud", "usdz"]}
        with TestClient(create_app(make_settings(redis_srv, data_dir))) as c:
            typo = {"intrinsics": json.dumps(intr), "options": json.dumps({"outputs": ["colmp"]})}
            bad = c.post("/v1/jobs", files=files, headers=AUTH_A, data=typo)
            assert bad.status_code == 422 and "outputs" in bad.json()["detail"], bad.text
            r = c.post(
                "/v1/jobs", files=files, headers=AUTH_A,
                data={"intrinsics": json.dumps(intr), "options": json.dumps(options)},
            )  # fmt: skip
            assert r.status_code == 202, r.text
            body = _wait(c, r.headers["location"], log)
            assert body["status"] == "succeeded", (body, log.read_text()[-4000:])
            links = body["links"]
            assert links["scene_glb"] is None and links["primitives_ply"] is None  # not asked for
            got = {}
            for field, (name, media) in EXPORTS.items():
                assert links[field] == f"/v1/jobs/{body['id']}/{name}"
                resp = c.get(links[field], headers=AUTH_A)
                assert resp.status_code == 200 and resp.headers["content-type"] == media
                assert f"{body['id']}-{name}" in resp.headers["content-disposition"]
                assert c.get(links[field], headers={"Authorization": f"Bearer {KEY_B}"}).status_code == 404
                got[name] = resp.content
            result = c.get(links["result"], headers=AUTH_A).json()
            # options.frame reaches the worker: the same pair in the z-up gravity world
            upright = {"outputs": ["json", "glb"], "frame": "gravity"}
            r = c.post(
                "/v1/jobs", files=files, headers=AUTH_A,
                data={"intrinsics": json.dumps(intr), "options": json.dumps(upright)},
            )  # fmt: skip
            body = _wait(c, r.headers["location"], log)
            assert body["status"] == "succeeded", (body, log.read_text()[-4000:])
            upright_result = c.get(body["links"]["result"], headers=AUTH_A).json()
            upright_glb = c.get(body["links"]["scene_glb"], headers=AUTH_A).content
    finally:
        stop_procs([worker])
    _check_gravity_frame(upright_result, upright_glb, result)
    # each download opens in its tool
    zipfile.ZipFile(io.BytesIO(got["colmap.zip"])).extractall(tmp_path / "colmap")
    rec = pycolmap.Reconstruction(str(tmp_path / "colmap" / "sparse" / "0"))
    T2 = np.array(result["views"][1]["T_1_from_k"])
    np.testing.assert_allclose(
        rec.find_image_with_name("view_02.jpg").projection_center(), T2[:3, 3], atol=1e-6
    )
    assert rec.num_points3D() > 0 and rec.compute_mean_reprojection_error() < 2.0
    check_no_file_is_empty(got)
    check_point_cloud(got["pointcloud.ply"], result)  # every vertex projects into its own pixel
    check_nerfstudio(got["nerfstudio.zip"], result)  # frames = the convention's literals x T_1_from_k
    (tmp_path / "scene.usdz").write_bytes(got["scene.usdz"])
    stage = Usd.Stage.Open(str(tmp_path / "scene.usdz"))
    assert stage.GetDefaultPrim().GetPath() == "/Scene"
    assert any(n.startswith("textures/") for n in zipfile.ZipFile(tmp_path / "scene.usdz").namelist())


def _check_gravity_frame(result: dict, glb_bytes: bytes, camera_result: dict) -> None:
    """A `frame: gravity` job: result.json stays in camera 1's frame and records the export frame; the GLB is
    in the z-up world it names (camera 1 where world_from_camera1 puts it, camera 1's up or the gravity's
    up along world +z, i.e. glTF +y)."""
    import trimesh

    from plana3r_core.export.glb import read_glb_json

    ef = result["export_frame"]
    assert ef["frame"] == "gravity" and ef["label"] == "gravity_z_up"
    np.testing.assert_allclose(
        result["views"][1]["T_1_from_k"], camera_result["views"][1]["T_1_from_k"], atol=1e-9
    )
    W = np.array(ef["world_from_camera1"])
    extras = read_glb_json(glb_bytes)["scenes"][0]["extras"]
    assert extras["frame"] == "gravity_z_up" and extras["gravity_source"] == ef["gravity_source"]
    up_1 = np.array(extras["gravity_up_camera1"])
    if ef["gravity_source"] == "none":
        np.testing.assert_allclose(up_1, [0, -1, 0])  # not decided: the camera held upright
    np.testing.assert_allclose(W[:3, :3] @ up_1, [0, 0, 1], atol=1e-9)
    scene = trimesh.load(io.BytesIO(glb_bytes), file_type="glb", force="scene")
    T_gl_from_cam2, _ = scene.graph.get("camera_1")
    gltf_from_zup = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])
    T2 = np.array(result["views"][1]["T_1_from_k"])
    np.testing.assert_allclose(np.asarray(T_gl_from_cam2)[:3, 3], gltf_from_zup @ (W @ T2)[:3, 3], atol=1e-5)
