"""The exports for other tools (COLMAP, nerfstudio, point cloud, USDZ) read back by those tools' own code,
on a real pair (tests/data/real) reconstructed by the tiny model, and on a synthetic three-view chain."""

from __future__ import annotations

import io
import json
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pycolmap
import pytest
from PIL import Image

from plana3r_core.export import colmap, pointcloud
from plana3r_core.reconstruction import Reconstruction


@pytest.fixture(scope="module")
def real_recon(real_pair_dir) -> Reconstruction:
    """The real pair through the whole pipeline (tiny model, poses from the matches)."""
    from plana3r_core.inputs.preprocess import load_image
    from plana3r_core.model import load_model
    from plana3r_core.options import ReconstructOptions
    from plana3r_core.pipeline import reconstruct

    scene = json.loads((real_pair_dir / "scene.json").read_text())
    images = [load_image(real_pair_dir / f["rgb"]) for f in scene["frames"][:2]]
    K = np.array(scene["K"])
    recon = reconstruct(images, [K, K], load_model("tiny"), ReconstructOptions())
    assert recon.views[1].extras["twoview"]["pose_source"] == "matches"
    return recon


def _unzip(data: bytes, tmp_path) -> zipfile.ZipFile:
    zf = zipfile.ZipFile(io.BytesIO(data))
    zf.extractall(tmp_path)
    return zf


def read_ply(data: bytes) -> np.ndarray:
    """A binary little-endian PLY's vertices, read from its header (independent of the writer's dtype)."""
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode("ascii").splitlines()
    assert header[:2] == ["ply", "format binary_little_endian 1.0"]
    types = {"float": "<f4", "uchar": "u1", "int": "<i4", "ushort": "<u2"}
    count = next(int(h.split()[2]) for h in header if h.startswith("element vertex"))
    fields = [(h.split()[2], types[h.split()[1]]) for h in header if h.startswith("property")]
    return np.frombuffer(data, np.dtype(fields), count, end)


# ---- COLMAP


def test_colmap_zip_reads_back_in_pycolmap(real_recon, tmp_path):
    zf = _unzip(colmap.colmap_zip(real_recon), tmp_path)
    names = set(zf.namelist())
    for base in ("cameras", "images", "points3D"):
        assert {f"sparse/0/{base}.bin", f"sparse/0/{base}.txt"} <= names
    assert {"images/view_01.jpg", "images/view_02.jpg"} <= names
    for fmt in ("binary", "text"):
        rec = pycolmap.Reconstruction()
        getattr(rec, f"read_{fmt}")(str(tmp_path / "sparse" / "0"))
        assert rec.num_reg_images() == 2 and rec.num_cameras() == 2
        for k, view in enumerate(real_recon.views):
            image = rec.find_image_with_name(f"view_{k + 1:02d}.jpg")
            np.testing.assert_allclose(image.projection_center(), view.T_1_from_k[:3, 3], atol=1e-6)
            R_1_from_k = image.cam_from_world().rotation.matrix().T
            np.testing.assert_allclose(R_1_from_k, view.T_1_from_k[:3, :3], atol=1e-9)
            cam = rec.cameras[image.camera_id]
            assert cam.model == pycolmap.CameraModelId.PINHOLE
            assert (cam.width, cam.height) == (view.width, view.height)
            # COLMAP's K = ours with the principal point shifted by half a pixel (corner origin)
            K_colmap = np.array(view.K, float)
            K_colmap[:2, 2] += 0.5
            np.testing.assert_allclose(cam.calibration_matrix(), K_colmap, atol=1e-9)
            assert Image.open(tmp_path / "images" / image.name).size == (view.width, view.height)
        assert rec.num_points3D() >= 10
        assert rec.compute_mean_reprojection_error() < 2.0
        for p in rec.points3D.values():
            assert p.track.length() >= 2
            assert p.error < 2.0
            for el in p.track.elements:
                image = rec.images[el.image_id]
                xy = rec.cameras[image.camera_id].img_from_cam(image.cam_from_world() * p.xyz)
                assert np.linalg.norm(xy - image.points2D[el.point2D_idx].xy) < 2.0
        assert any(p.color.any() for p in rec.points3D.values())


def test_glb_and_colmap_agree_on_view_2(real_recon, tmp_path):
    import trimesh

    from plana3r_core.export import glb

    (tmp_path / "scene.glb").write_bytes(glb.export_glb(real_recon))
    scene = trimesh.load(tmp_path / "scene.glb")
    T_world_from_cam2, _ = scene.graph.get("camera_1")
    centre_gltf = np.asarray(T_world_from_cam2)[:3, 3]
    centre_glb = np.diag([1.0, -1.0, -1.0]) @ centre_gltf  # glTF (y up, z back) -> camera 1 OpenCV
    _unzip(colmap.colmap_zip(real_recon), tmp_path)
    rec = pycolmap.Reconstruction(str(tmp_path / "sparse" / "0"))
    centre_colmap = rec.find_image_with_name("view_02.jpg").projection_center()
    assert np.linalg.norm(centre_colmap) > 0.01  # the camera moved
    np.testing.assert_allclose(centre_glb, centre_colmap, atol=1e-5)
    np.testing.assert_allclose(centre_glb, real_recon.views[1].T_1_from_k[:3, 3], atol=1e-5)  # the pose


def _synthetic_chain() -> tuple[Reconstruction, np.ndarray]:
    """Three views looking at a cloud of points; pairs (1, 2), (2, 3) matched on the points seen in both."""
    from planes_fixtures import K, make_view

    rng = np.random.default_rng(3)
    X = rng.uniform([-1, -0.7, 2.5], [1, 0.7, 4.0], (60, 3))
    poses = []
    for k in range(3):
        a = np.deg2rad(4 * k)
        T = np.eye(4)
        T[:3, :3] = [[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]]
        T[:3, 3] = [0.2 * k, 0.02 * k, 0.0]
        poses.append(T)
    views = [make_view(k, poses[k]) for k in range(3)]

    def project(k, P):
        Xk = (P - poses[k][:3, 3]) @ poses[k][:3, :3]
        x = Xk @ K.T
        return x[:, :2] / x[:, 2:]

    for k in (1, 2):
        seen = np.arange(60) if k == 1 else np.arange(20, 60)  # points 0-19 only in the first pair
        views[k].extras["twoview_matches"] = {
            "pixels_1": project(k - 1, X[seen]), "pixels_2": project(k, X[seen]), "points_1": X[seen],
        }  # fmt: skip
    views[2].extras["twoview_matches"]["pixels_2"][0] += 25.0  # one bad match: dropped by reprojection
    return Reconstruction(model="synthetic", views=views, primitives=None), X


def test_tracks_join_pairs_and_drop_bad_matches():
    recon, X = _synthetic_chain()
    t = colmap.build_tracks(recon)
    lengths = sorted(len(o) for o in t.observations)
    assert (
        lengths.count(3) == 39 and lengths.count(2) == 20
    )  # 40 three-view tracks, one broken by the bad match
    assert len(t.keypoints[1]) == 60  # view 2's keypoints are shared by both pairs
    dist = np.linalg.norm(t.xyz[:, None] - X[None], axis=2).min(1)
    assert dist.max() < 1e-6


# ---- point cloud


def test_pointcloud_points_project_into_their_pixels(real_recon):
    verts = read_ply(pointcloud.pointcloud_ply(real_recon))
    assert {"x", "y", "z", "red", "green", "blue", "plane_id", "view", "u", "v"} <= set(verts.dtype.names)
    n_valid = sum(int((v.plane_depth > 0).sum()) for v in real_recon.views)
    assert len(verts) == min(n_valid, pointcloud.MAX_POINTS)
    X = np.stack([verts["x"], verts["y"], verts["z"]], 1).astype(np.float64)
    for view in real_recon.views:
        sel = verts["view"] == view.index
        assert sel.sum() > 1000
        T = np.linalg.inv(view.T_1_from_k)
        Xk = X[sel] @ T[:3, :3].T + T[:3, 3]
        x = Xk @ view.K.T
        uv = x[:, :2] / x[:, 2:]
        err = np.linalg.norm(uv - np.stack([verts["u"][sel], verts["v"][sel]], 1), axis=1)
        assert err.max() < 0.5, err.max()
        u, v = verts["u"][sel].astype(int), verts["v"][sel].astype(int)
        np.testing.assert_array_equal(verts["plane_id"][sel], view.labels[v, u])
        np.testing.assert_array_equal(verts["red"][sel], view.image[v, u, 0])
        np.testing.assert_allclose(Xk[:, 2], view.plane_depth[v, u], rtol=1e-5)


def test_pointcloud_cap_is_applied_per_view(real_recon):
    verts = read_ply(pointcloud.pointcloud_ply(real_recon, max_points=5000))
    assert 4990 <= len(verts) <= 5000
    counts = np.bincount(verts["view"], minlength=2)
    valid = np.array([(v.plane_depth > 0).sum() for v in real_recon.views])
    np.testing.assert_allclose(counts / counts.sum(), valid / valid.sum(), atol=0.01)


# ---- nerfstudio


@pytest.mark.slow  # the first run builds nerfstudio's venv (~7 min, cached)
def test_nerfstudio_transforms_read_back_by_its_convention(real_recon, tmp_path):
    """Read as nerfstudio's data conventions page describes transforms.json: camera-to-world matrices,
    OpenGL camera axes (+Y up, looking along -Z), a ray of pixel (i, j) through (i + 0.5, j + 0.5)."""
    from plana3r_core.export import nerfstudio

    zf = _unzip(nerfstudio.nerfstudio_zip(real_recon), tmp_path)
    meta = json.loads((tmp_path / "transforms.json").read_text())
    assert meta["camera_model"] == "OPENCV"
    applied = np.eye(4)
    applied[:3] = np.array(meta["applied_transform"])
    ours_from_world = np.linalg.inv(applied)
    ply = read_ply((tmp_path / meta["ply_file_path"]).read_bytes())
    Xw = np.stack([ply["x"], ply["y"], ply["z"]], 1).astype(np.float64)
    up = ours_from_world[:3, :3] @ [0, 0, 1.0]
    np.testing.assert_allclose(up, [0, -1, 0])  # world +Z = camera 1's up (-y in OpenCV)
    assert len(meta["frames"]) == 2 and set(zf.namelist()) >= {f["file_path"] for f in meta["frames"]}
    for k, (frame, view) in enumerate(zip(meta["frames"], real_recon.views, strict=True)):
        assert frame["file_path"] == f"images/view_{k + 1:02d}.jpg"
        assert (frame["w"], frame["h"]) == (view.width, view.height)
        c2w = np.array(frame["transform_matrix"])
        centre = (ours_from_world @ c2w[:, 3])[:3]
        np.testing.assert_allclose(centre, view.T_1_from_k[:3, 3], atol=1e-9)
        look = ours_from_world[:3, :3] @ (c2w[:3, :3] @ [0, 0, -1.0])
        np.testing.assert_allclose(look, view.T_1_from_k[:3, 2], atol=1e-9)  # our camera's +z
        # the point cloud projects into the pixels it came from through nerfstudio's pinhole
        sel = ply["view"] == k
        Xc = (np.linalg.inv(c2w) @ np.c_[Xw[sel], np.ones(sel.sum())].T)[:3].T
        i = frame["cx"] + frame["fl_x"] * Xc[:, 0] / -Xc[:, 2] - 0.5
        j = frame["cy"] - frame["fl_y"] * Xc[:, 1] / -Xc[:, 2] - 0.5
        err = np.hypot(i - ply["u"][sel], j - ply["v"][sel])
        assert sel.sum() > 1000 and err.max() < 0.5
    # and as nerfstudio's own dataparser reads it (orientation, centring, auto-scale off), its Cameras
    # shooting each sampled point's pixel: the point lies on that ray
    rng = np.random.default_rng(0)
    pick = rng.choice(len(ply), 200, replace=False)
    picked = [[int(ply["view"][i]), int(ply["u"][i]), int(ply["v"][i])] for i in pick]
    (tmp_path / "pixels.json").write_text(json.dumps(picked))
    got = _nerfstudio_reads(tmp_path, tmp_path / "pixels.json")
    assert got["image_filenames"] == [f["file_path"] for f in meta["frames"]]
    # nerfstudio composes our applied_transform into its own: camera 1's OpenCV frame -> its world (+Z up)
    np.testing.assert_allclose(got["dataparser_transform"], [[1, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0]])
    assert got["dataparser_scale"] == 1.0
    for k, (frame, view) in enumerate(zip(meta["frames"], real_recon.views, strict=True)):
        np.testing.assert_allclose(
            got["camera_to_worlds"][k], np.array(frame["transform_matrix"])[:3], atol=1e-5
        )
        want = [view.K[0, 0], view.K[1, 1], view.K[0, 2] + 0.5, view.K[1, 2] + 0.5]
        assert [got[n][k] for n in ("fx", "fy", "cx", "cy")] == pytest.approx(want, rel=1e-6)
    o, d = np.array(got["origins"]).reshape(-1, 3), np.array(got["directions"]).reshape(-1, 3)
    X = Xw[pick] - o
    along = np.einsum("ij,ij->i", X, d)
    off = np.linalg.norm(X - along[:, None] * d, axis=1)
    assert (along > 0).all() and (off < 1e-4 * along + 1e-5).all(), off.max()


NERFSTUDIO_VENV = Path.home() / ".cache" / "plana3r" / "nerfstudio-1.1.5"
NERFSTUDIO_REQUIREMENTS = Path(__file__).parents[1] / "data" / "nerfstudio-1.1.5-venv.txt"


def _nerfstudio_python() -> Path:
    """The python of a separate venv with nerfstudio 1.1.5 (tests/data/nerfstudio-1.1.5-venv.txt), made on
    first use from the package registry (about 4 minutes, 1 GB) and cached; nerfstudio's own pins do not
    install beside the main venv's torch and OpenCV."""
    py = NERFSTUDIO_VENV / "bin" / "python"
    if py.is_file():
        return py
    tmp = NERFSTUDIO_VENV.with_name(NERFSTUDIO_VENV.name + ".building")
    shutil.rmtree(tmp, ignore_errors=True)
    subprocess.run([sys.executable, "-m", "venv", str(tmp)], check=True)
    pip = [str(tmp / "bin" / "pip"), "install", "-q", "--no-deps", "-r", str(NERFSTUDIO_REQUIREMENTS)]
    subprocess.run(pip, check=True, timeout=1800)
    tmp.rename(NERFSTUDIO_VENV)
    return py


def _nerfstudio_reads(folder: Path, pixels: Path) -> dict:
    script = Path(__file__).with_name("nerfstudio_read.py")
    out = subprocess.run([str(_nerfstudio_python()), str(script), str(folder), str(pixels)], check=True,
                         capture_output=True, text=True, timeout=600, cwd=folder)  # fmt: skip
    return json.loads(out.stdout.strip().splitlines()[-1])


# ---- USDZ


def _validation_errors(stage) -> list[str]:
    """Every validator usd-core registers (geometry, shading, USDZ package rules, ...), run on the stage."""
    from pxr import UsdValidation

    registry = UsdValidation.ValidationRegistry()
    validators = registry.GetOrLoadAllValidators()
    names = {v.GetMetadata().name for v in validators}
    assert {"usdUtilsValidators:UsdzPackageValidator", "usdUtilsValidators:RootPackageValidator"} <= names
    assert {"usdShadeValidators:ShaderSdrCompliance", "usdGeomValidators:StageMetadataChecker"} <= names
    errors = UsdValidation.ValidationContext(validators).Validate(stage)
    return [e.GetErrorAsString() for e in errors if not e.HasNoError()]


def _corners(prims, i: int) -> np.ndarray:
    """Primitive i's 4 corners c + (±r_x) x + (±r_y) y from its centre, unit quaternion (w, x, y, z) and
    half-extents, order (-,-), (+,-), (+,+), (-,+)."""
    w, x, y, z = prims.quats[i].double().numpy()
    R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                  [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                  [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])  # fmt: skip
    c, (rx, ry) = prims.centers[i].double().numpy(), prims.radii[i].double().numpy()
    return np.array(
        [c + sx * rx * R[:, 0] + sy * ry * R[:, 1] for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
    )


@pytest.mark.parametrize("textured", [False, True])
def test_usdz_opens_and_passes_every_validator(real_recon, tmp_path, textured):
    from pxr import Usd, UsdGeom, UsdShade

    from plana3r_core.export import glb, usdz

    path = tmp_path / "scene.usdz"
    path.write_bytes(usdz.export_usdz(real_recon, textured=textured))
    stage = Usd.Stage.Open(str(path))
    assert stage is not None
    assert _validation_errors(stage) == []
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y and UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    assert stage.GetDefaultPrim().GetPath() == "/Scene"
    planes = [p for p in real_recon.planes if len(p.members)]
    prims = real_recon.plane_primitives
    meshes = [UsdGeom.Mesh(p) for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)]
    assert len(meshes) == len(planes) >= 1
    for plane in planes:
        mesh = UsdGeom.Mesh(stage.GetPrimAtPath(f"/Scene/Planes/plane_{plane.id:03d}"))
        P = np.array(mesh.GetPointsAttr().Get(), np.float64) @ np.diag([1.0, -1.0, -1.0])  # Y-up -> OpenCV
        V = np.concatenate([_corners(prims, int(i)) for i in plane.members])  # the member rectangles' own
        np.testing.assert_allclose(P, V, atol=1e-5)  # corners, metres
        material = UsdShade.MaterialBindingAPI(mesh.GetPrim()).ComputeBoundMaterial()[0]
        assert material
        textures = [s for s in Usd.PrimRange(material.GetPrim()) if s.GetName() == "Texture"]
        assert bool(textures) == (textured and glb.texture_view(plane) is not None)
        for t in textures:
            asset = UsdShade.Shader(t).GetInput("file").Get()
            assert asset.resolvedPath and ".usdz[" in asset.resolvedPath  # inside the package
    if textured:
        assert any(glb.texture_view(p) is not None for p in planes)
        names = zipfile.ZipFile(path).namelist()
        assert names[0] == "scene.usdc" and any(n.startswith("textures/view_") for n in names)
