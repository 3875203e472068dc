"""options.frame: every export in camera 1's frame and in the z-up gravity frame, each read back by its own
tool (trimesh for GLB and PLY, usd-core for USDZ, pycolmap for COLMAP, nerfstudio's transforms.json
convention), compared with the truth of the fixture.

The fixture is the synthetic room corner of bench/scenes.py (floor, left wall, back wall; no noise) built in
a level frame L (OpenCV axes with y straight down; camera 1 at the origin, 1.2 m above the floor y_L = 1.2),
seen by a camera 1 pitched 20° down and rolled 6°. Its gravity is the truth (no gravity step yet): up =
-y_L, room axes x_L and z_L, camera height 1.2 m. So the truth z-up world is, in L's coordinates,
world = (x_L, z_L, 1.2 - y_L): the floor z = 0, the left wall x = -2, the back wall y = 5 (in glTF's +Y-up
axes (x, y, z)_gltf = (x, z, -y)_world: the floor y = 0, the left wall x = -2, the back wall z = -5).
"""

from __future__ import annotations

import io
import json
import zipfile

import numpy as np
import pycolmap
import pytest
import torch
import trimesh
from planes_fixtures import K, make_view, second_pose

from bench import scenes
from plana3r_core.export import colmap, glb, nerfstudio, ply, pointcloud, usdz, write_artifacts
from plana3r_core.export.frame import export_frame
from plana3r_core.options import ReconstructOptions
from plana3r_core.planes.stage import build_planes
from plana3r_core.reconstruction import Reconstruction
from plana3r_core.room.frame import Gravity

FLOOR_Y_L = 1.2  # the floor of bench/scenes.ROOM, 1.2 m below camera 1
PER_PATCH = (8, 6)
N_PATCH = PER_PATCH[0] * PER_PATCH[1]  # rectangles per patch; ROOM = floor, left wall, back wall
TOL = 0.01  # 1 cm
T_WORLD_FROM_L = np.array([[1.0, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, FLOOR_Y_L], [0, 0, 0, 1]])
GLTF_FROM_WORLD = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])  # z-up -> glTF +Y up
GLTF_FROM_CAMERA = np.diag([1.0, -1, -1])  # OpenCV -> glTF


def _rot(axis: int, deg: float) -> np.ndarray:
    a = np.deg2rad(deg)
    c, s = np.cos(a), np.sin(a)
    i, j = [k for k in range(3) if k != axis]
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


def _homogeneous(X: np.ndarray, T: np.ndarray) -> np.ndarray:
    return X @ T[:3, :3].T + T[:3, 3]


class Truth:
    """The fixture's geometry in the level frame L and the maps between L, camera 1 and the world."""

    def __init__(self, pitch_deg: float, roll_deg: float) -> None:
        self.T_L_from_1 = np.eye(4)
        self.T_L_from_1[:3, :3] = _rot(0, -pitch_deg) @ _rot(2, roll_deg)  # camera 1 looks down: +y_L
        self.T_1_from_L = np.linalg.inv(self.T_L_from_1)

    def gravity(self) -> Gravity:
        R = self.T_1_from_L[:3, :3]
        return Gravity(
            up=R @ [0, -1.0, 0], axes=np.stack([R @ [1.0, 0, 0], R @ [0, 0, 1.0]]), source="lines",
            confidence=1.0, n_segments=100, reason="the fixture's truth", floor_height_m=FLOOR_Y_L,
        )  # fmt: skip

    def world(self, X_L: np.ndarray, frame: str) -> np.ndarray:
        """Truth coordinates in the export frame's world of points given in L."""
        return _homogeneous(X_L, T_WORLD_FROM_L if frame == "gravity" else self.T_1_from_L)

    def height(self, X: np.ndarray, frame: str) -> np.ndarray:
        """Height above the true floor of points in the export frame's world."""
        if frame == "gravity":
            return X[:, 2]
        return FLOOR_Y_L - _homogeneous(X, self.T_L_from_1)[:, 1]


def _room_points(rng: np.random.Generator) -> np.ndarray:
    """[N, 3] truth points (L) on the floor, the left wall and the back wall, 40 each."""
    n = 40
    floor = np.stack([rng.uniform(-1.6, 1.6, n), np.full(n, FLOOR_Y_L), rng.uniform(2.4, 4.8, n)], 1)
    left = np.stack([np.full(n, -2.0), rng.uniform(-1.0, 1.1, n), rng.uniform(2.4, 4.8, n)], 1)
    back = np.stack([rng.uniform(-1.8, 1.8, n), rng.uniform(-1.0, 1.1, n), np.full(n, 5.0)], 1)
    return np.concatenate([floor, left, back])


def _project(X_1: np.ndarray, T_1_from_k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    Xk = _homogeneous(X_1, np.linalg.inv(T_1_from_k))
    x = Xk @ K.T
    uv = x[:, :2] / x[:, 2:]
    seen = (Xk[:, 2] > 0.1) & (uv >= 0).all(1) & (uv[:, 0] <= 127) & (uv[:, 1] <= 95)
    return uv, seen


def _scene(truth: Truth, with_gravity: bool) -> tuple[Reconstruction, np.ndarray]:
    prims_L = scenes.room_scene(PER_PATCH, views=2)
    prims = prims_L.transformed(torch.as_tensor(truth.T_1_from_L), 0)
    views = [make_view(0, np.eye(4)), make_view(1, second_pose())]
    X_L = _room_points(np.random.default_rng(5))
    X_1 = _homogeneous(X_L, truth.T_1_from_L)
    uv1, s1 = _project(X_1, views[0].T_1_from_k)
    uv2, s2 = _project(X_1, views[1].T_1_from_k)
    keep = s1 & s2
    views[1].extras["twoview_matches"] = {"pixels_1": uv1[keep], "pixels_2": uv2[keep], "points_1": X_1[keep]}
    recon = Reconstruction(model="synthetic", views=views, primitives=prims)
    build_planes(recon, ReconstructOptions(min_mask_px=100), backend="reference")
    recon.gravity = truth.gravity() if with_gravity else None
    return recon, X_L[keep]


@pytest.fixture(scope="module")
def tilted():
    truth = Truth(pitch_deg=20.0, roll_deg=6.0)
    recon, X_L = _scene(truth, with_gravity=True)
    return truth, recon, X_L


def _floor_ids(recon: Reconstruction) -> set[int]:
    """Instance ids of the floor rectangles (the first patch of each view in bench/scenes.room_scene)."""
    per_view = 3 * N_PATCH
    idx = np.concatenate([np.arange(N_PATCH) + v * per_view for v in range(2)])
    ids = set(recon.primitive_plane[idx].tolist()) - {0}
    assert len(ids) == 1, ids  # one floor instance (noise-free fixture)
    return ids


def _floor_rect(k: int) -> bool:
    return (k % (3 * N_PATCH)) < N_PATCH


FRAMES = ["camera", "gravity"]


# ---- GLB (trimesh)


def _glb_nodes(data: bytes) -> dict[str, np.ndarray]:
    """Each mesh node's vertices in glTF scene coordinates (the node transforms applied), via trimesh."""
    scene = trimesh.load(io.BytesIO(data), file_type="glb", force="scene")
    out = {}
    for node in scene.graph.nodes_geometry:
        T, geom = scene.graph[node]
        out[node] = trimesh.transform_points(scene.geometry[geom].vertices, T)
    return out


@pytest.mark.parametrize("frame", FRAMES)
def test_glb_floor_and_walls_in_each_frame(tilted, frame):
    truth, recon, _ = tilted
    data = glb.export_glb(recon, frame=export_frame(recon, frame))
    nodes = _glb_nodes(data)
    (floor_id,) = _floor_ids(recon)
    V_gl = nodes[f"plane_{floor_id:03d}"]
    to_world = GLTF_FROM_WORLD if frame == "gravity" else GLTF_FROM_CAMERA
    V = V_gl @ to_world  # back from glTF axes (rows: v_world = to_world^T v_gltf)
    assert np.abs(truth.height(V, frame)).max() < TOL
    if frame == "gravity":
        # "z = 0" of the world is glTF y = 0 (+Y up); every plane vertex at or above the floor, walls upright
        assert np.abs(V_gl[:, 1]).max() < TOL
        every = np.concatenate(list(v for k, v in nodes.items() if k.startswith("plane_")))
        assert every[:, 1].min() > -TOL and every[:, 1].max() > 2.0  # the walls reach up ~2.3 m
        walls = {k: v for k, v in nodes.items() if k.startswith("plane_") and k != f"plane_{floor_id:03d}"}
        assert any(np.abs(v[:, 0] + 2.0).max() < TOL for v in walls.values())  # left wall: x = -2
        assert any(np.abs(v[:, 2] + 5.0).max() < TOL for v in walls.values())  # back wall: glTF z = -5
        # camera 1 stands 1.2 m above the floor at the origin; camera 2 where the truth puts it
        c2_L = _homogeneous(second_pose()[:3, 3][None], truth.T_L_from_1)
        c2_gl = GLTF_FROM_WORLD @ _homogeneous(c2_L, T_WORLD_FROM_L)[0]
        np.testing.assert_allclose(nodes["camera_0_frustum"][0], [0, FLOOR_Y_L, 0], atol=1e-5)
        np.testing.assert_allclose(nodes["camera_1_frustum"][0], c2_gl, atol=1e-5)
    else:  # today's file: the camera frame, unchanged
        assert data == glb.export_glb(recon)
        np.testing.assert_allclose(nodes["camera_0_frustum"][0], 0, atol=1e-7)
    extras = glb.read_glb_json(data)["scenes"][0]["extras"]
    assert extras["frame"] == {"camera": "camera1_opencv", "gravity": "gravity_z_up"}[frame]
    assert extras["frame_option"] == frame and extras["gravity_source"] == "lines"
    # the upright transform (the page's toggle) is the truth's in both frames
    np.testing.assert_allclose(extras["gravity_T_world_from_1"], T_WORLD_FROM_L @ truth.T_L_from_1, atol=1e-9)


# ---- USDZ (usd-core)


@pytest.mark.parametrize("frame", FRAMES)
def test_usdz_floor_in_each_frame(tilted, frame, tmp_path):
    from pxr import Usd, UsdGeom

    truth, recon, _ = tilted
    path = tmp_path / "scene.usdz"
    path.write_bytes(usdz.export_usdz(recon, frame=export_frame(recon, frame)))
    stage = Usd.Stage.Open(str(path))
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y and UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    layer = stage.GetRootLayer().customLayerData
    assert layer["frame"] == {"camera": "camera1_opencv", "gravity": "gravity_z_up"}[frame]
    assert layer["gravity_source"] == "lines"
    (floor_id,) = _floor_ids(recon)
    cache = UsdGeom.XformCache()
    prim = stage.GetPrimAtPath(f"/Scene/Planes/plane_{floor_id:03d}")
    M = np.array(cache.GetLocalToWorldTransform(prim)).T  # USD matrices are row-vector convention
    P = np.array(UsdGeom.Mesh(prim).GetPointsAttr().Get(), np.float64)
    P = _homogeneous(P, M)
    to_world = GLTF_FROM_WORLD if frame == "gravity" else GLTF_FROM_CAMERA
    assert np.abs(truth.height(P @ to_world, frame)).max() < TOL
    if frame == "gravity":
        assert np.abs(P[:, 1]).max() < TOL  # Y-up stage: the floor at y = 0
        every = np.concatenate(
            [np.array(UsdGeom.Mesh(p).GetPointsAttr().Get()) for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)]
        )
        assert every[:, 1].min() > -TOL and every[:, 1].max() > 2.0  # the walls stand on it (+Y up)


# ---- primitives.ply and pointcloud.ply (trimesh)


@pytest.mark.parametrize("frame", FRAMES)
def test_primitives_ply_floor_in_each_frame(tilted, frame):
    truth, recon, _ = tilted
    data = ply.ply_bytes(recon.primitives, recon.primitive_plane, export_frame(recon, frame))
    mesh = trimesh.load(io.BytesIO(data), file_type="ply", process=False)
    V = np.asarray(mesh.vertices).reshape(-1, 4, 3)  # 4 corners per rectangle, in primitive order
    floor = np.array([_floor_rect(k) for k in range(len(V))])
    h = truth.height(V.reshape(-1, 3), frame).reshape(-1, 4)
    assert np.abs(h[floor]).max() < TOL
    assert h[~floor].max() > 2.0  # the walls stand on it, up to ~2.4 m
    header = data.split(b"end_header")[0].decode()
    if frame == "gravity":
        assert "z-up gravity frame" in header and "gravity from lines" in header
    else:
        assert "camera 1 OpenCV frame" in header


@pytest.mark.parametrize("frame", FRAMES)
def test_pointcloud_floor_in_each_frame(tilted, frame):
    truth, recon, _ = tilted
    data = pointcloud.pointcloud_ply(recon, export_frame(recon, frame))
    pc = trimesh.load(io.BytesIO(data), file_type="ply")
    raw = pc.metadata["_ply_raw"]["vertex"]["data"]
    X = np.asarray(pc.vertices, np.float64)
    (floor_id,) = _floor_ids(recon)
    on_floor = raw["plane_id"] == floor_id
    assert on_floor.sum() > 1000
    assert np.abs(truth.height(X[on_floor], frame)).max() < TOL
    assert truth.height(X, frame).min() > -TOL  # nothing under the floor
    if frame == "gravity":
        assert np.abs(X[on_floor, 2]).max() < TOL


# ---- COLMAP (pycolmap)


@pytest.mark.parametrize("frame", FRAMES)
def test_colmap_points_and_cameras_in_each_frame(tilted, frame, tmp_path):
    truth, recon, X_L = tilted
    zf = zipfile.ZipFile(io.BytesIO(colmap.colmap_zip(recon, export_frame(recon, frame))))
    zf.extractall(tmp_path)
    rec = pycolmap.Reconstruction(str(tmp_path / "sparse" / "0"))
    truth_world = truth.world(X_L, frame)
    xyz = np.array([p.xyz for p in rec.points3D.values()])
    assert len(xyz) >= 0.9 * len(X_L)
    d = np.linalg.norm(xyz[:, None] - truth_world[None], axis=2)
    assert d.min(1).max() < 1e-3  # every point where the truth puts it
    floor_pts = np.abs(X_L[d.argmin(1), 1] - FLOOR_Y_L) < 1e-9
    assert floor_pts.sum() >= 10
    assert np.abs(truth.height(xyz[floor_pts], frame)).max() < TOL
    c1 = rec.find_image_with_name("view_01.jpg").projection_center()
    c2 = rec.find_image_with_name("view_02.jpg").projection_center()
    c2_L = _homogeneous(second_pose()[:3, 3][None], truth.T_L_from_1)
    np.testing.assert_allclose(c1, truth.world(np.zeros((1, 3)), frame)[0], atol=1e-6)
    np.testing.assert_allclose(c2, truth.world(c2_L, frame)[0], atol=1e-6)
    readme = (tmp_path / "README.txt").read_text()
    meta = json.loads((tmp_path / "plana3r_frame.json").read_text())
    assert meta["frame_option"] == frame and f"options.frame = {frame}" in readme


# ---- nerfstudio (its transforms.json convention)


@pytest.mark.parametrize("frame", FRAMES)
def test_nerfstudio_is_z_up_in_each_frame(tilted, frame, tmp_path):
    truth, recon, _ = tilted
    zf = zipfile.ZipFile(io.BytesIO(nerfstudio.nerfstudio_zip(recon, export_frame(recon, frame))))
    zf.extractall(tmp_path)
    meta = json.loads((tmp_path / "transforms.json").read_text())
    assert meta["plana3r"]["frame_option"] == frame
    c2w = np.array(meta["frames"][0]["transform_matrix"])
    look = -c2w[:3, 2]  # OpenGL camera axes: the camera looks along -Z
    look_L = truth.T_L_from_1[:3, :3] @ [0, 0, 1.0]
    if frame == "gravity":  # nerfstudio's world is the gravity world itself: +Z up, the floor z = 0
        np.testing.assert_allclose(c2w[:3, 3], [0, 0, FLOOR_Y_L], atol=1e-9)
        np.testing.assert_allclose(look, T_WORLD_FROM_L[:3, :3] @ look_L, atol=1e-9)
    else:  # camera 1's up as +Z: the tilt stays (the floor is not level)
        np.testing.assert_allclose(c2w[:3, 3], 0, atol=1e-12)
        np.testing.assert_allclose(look, [0, 1, 0], atol=1e-12)
    applied = np.eye(4)
    applied[:3] = meta["applied_transform"]
    pc = trimesh.load(tmp_path / meta["ply_file_path"])
    raw = pc.metadata["_ply_raw"]["vertex"]["data"]
    (floor_id,) = _floor_ids(recon)
    Xw = np.asarray(pc.vertices, np.float64)[raw["plane_id"] == floor_id]
    X1 = _homogeneous(Xw, np.linalg.inv(applied))  # inv(applied_transform): back to camera 1
    assert np.abs(truth.height(X1, "camera")).max() < TOL
    if frame == "gravity":
        assert np.abs(Xw[:, 2]).max() < TOL


# ---- no gravity decided: `gravity` still works, with the camera upright, and says so


def test_gravity_frame_without_a_decision_is_camera_upright_and_says_so(tmp_path):
    truth = Truth(pitch_deg=0.0, roll_deg=0.0)  # an upright camera: "held upright" is the truth here
    recon, _ = _scene(truth, with_gravity=False)
    options = ReconstructOptions(frame="gravity", outputs=["glb", "ply", "json", "pointcloud", "colmap"])
    paths = write_artifacts(recon, tmp_path, options)
    data = paths["scene.glb"].read_bytes()
    extras = glb.read_glb_json(data)["scenes"][0]["extras"]
    assert extras["frame"] == "gravity_z_up" and extras["gravity_source"] == "none"
    assert "not decided" in extras["frame_note"]
    (floor_id,) = _floor_ids(recon)
    V_gl = _glb_nodes(data)[f"plane_{floor_id:03d}"]
    assert np.abs(V_gl[:, 1] + FLOOR_Y_L).max() < TOL  # z up, camera 1 at the origin: floor 1.2 m below
    assert b"not decided" in paths["primitives.ply"].read_bytes().split(b"end_header")[0]
    assert b"not decided" in paths["pointcloud.ply"].read_bytes().split(b"end_header")[0]
    assert "not decided" in zipfile.ZipFile(paths["colmap.zip"]).read("README.txt").decode()
    result = json.loads(paths["result.json"].read_text())
    assert result["export_frame"]["frame"] == "gravity" and result["export_frame"]["gravity_source"] == "none"
    # result.json stays in camera 1's frame
    assert result["views"][0]["T_1_from_k"] == np.eye(4).tolist()


def test_a_reason_with_a_newline_and_a_degree_sign_keeps_the_ply_headers_valid(tilted):
    from dataclasses import replace

    _, recon, _ = tilted
    reason = "lines 1.2° from the floor\nsecond line"  # an undecided gravity's reason goes into the comment
    odd = replace(recon, gravity=replace(recon.gravity, source="none", reason=reason))
    ef = export_frame(odd, "gravity")
    for data in (ply.ply_bytes(odd.primitives, odd.primitive_plane, ef), pointcloud.pointcloud_ply(odd, ef)):
        lines = data.split(b"end_header\n")[0].decode("ascii").splitlines()
        assert all(h.split()[0] in ("ply", "format", "comment", "element", "property") for h in lines)
        assert any("1.2 deg from the floor second line" in h for h in lines)
        assert len(trimesh.load(io.BytesIO(data), file_type="ply", process=False).vertices) > 0


def test_write_artifacts_follows_options_frame(tilted, tmp_path):
    truth, recon, _ = tilted
    paths = write_artifacts(recon, tmp_path, ReconstructOptions(frame="gravity", outputs=["glb", "json"]))
    (floor_id,) = _floor_ids(recon)
    V_gl = _glb_nodes(paths["scene.glb"].read_bytes())[f"plane_{floor_id:03d}"]
    assert np.abs(V_gl[:, 1]).max() < TOL
    result = json.loads(paths["result.json"].read_text())
    W = np.array(result["export_frame"]["world_from_camera1"])
    np.testing.assert_allclose(W, T_WORLD_FROM_L @ truth.T_L_from_1, atol=1e-9)
    assert result["export_frame"]["label"] == "gravity_z_up"
    np.testing.assert_allclose(np.array(result["views"][1]["T_1_from_k"]), second_pose(), atol=1e-9)
