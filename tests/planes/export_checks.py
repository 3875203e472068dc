"""Checks of the exports for other tools against result.json, read with nothing of the exporters' code: the
PLY header parsed here, each vertex projected into the pixel it says it came from, nerfstudio's frames
against the documented convention written out as literals (tests/planes/test_reconstruct_cli.py and
tests/service/test_service_exports.py)."""

from __future__ import annotations

import io
import json
import zipfile

import numpy as np

PLY_TYPES = {"float": "<f4", "uchar": "u1", "int": "<i4", "ushort": "<u2", "double": "<f8"}
# nerfstudio's world (+Z up) from camera 1's OpenCV frame, and OpenGL camera axes: docs/api.md "Exports"
WORLD_FROM_1 = np.array([[1.0, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0], [0, 0, 0, 1]])
GL = np.diag([1.0, -1.0, -1.0, 1.0])


def read_ply_vertices(data: bytes) -> np.ndarray:
    """The vertex records of a binary little-endian PLY, typed from its own header."""
    head, _, body = data.partition(b"end_header\n")
    lines = head.decode("ascii").splitlines()
    assert lines[:2] == ["ply", "format binary_little_endian 1.0"], lines[:2]
    n = next(int(ln.split()[2]) for ln in lines if ln.startswith("element vertex"))
    props = [ln.split() for ln in lines if ln.startswith("property")]
    dtype = np.dtype([(p[2], PLY_TYPES[p[1]]) for p in props])
    return np.frombuffer(body, dtype, count=n)


def _project(X: np.ndarray, T_1_from_k: np.ndarray, K: np.ndarray) -> np.ndarray:
    Xk = (X - T_1_from_k[:3, 3]) @ T_1_from_k[:3, :3]
    uv = Xk @ np.asarray(K).T
    return uv[:, :2] / uv[:, 2:3]


def check_point_cloud(ply: bytes, result: dict, world_from_1: np.ndarray | None = None) -> int:
    """Every vertex projects into the pixel (u, v) of the view it names (camera 1's frame, or world_from_1 ·
    it); returns the vertex count."""
    v = read_ply_vertices(ply)
    assert len(v) > 100
    X = np.c_[v["x"], v["y"], v["z"]].astype(np.float64)
    if world_from_1 is not None:
        X = (X - world_from_1[:3, 3]) @ world_from_1[:3, :3]  # back to camera 1
    for k, view in enumerate(result["views"]):
        m = v["view"] == k
        assert m.any(), k
        uv = _project(X[m], np.asarray(view["T_1_from_k"]), view["K"])
        np.testing.assert_allclose(uv, np.c_[v["u"][m], v["v"][m]], atol=0.01)  # float32 coordinates
    return len(v)


def check_nerfstudio(data: bytes, result: dict) -> None:
    """transforms.json's frames are WORLD_FROM_1 · T_1_from_k · GL with K's cx, cy + 0.5, and its point cloud
    projects through them."""
    zf = zipfile.ZipFile(io.BytesIO(data))
    assert all(zf.getinfo(n).file_size > 0 for n in zf.namelist()), "an empty file in nerfstudio.zip"
    meta = json.loads(zf.read("transforms.json"))
    assert len(meta["frames"]) == len(result["views"])
    for f, view in zip(meta["frames"], result["views"], strict=True):
        want = WORLD_FROM_1 @ np.asarray(view["T_1_from_k"]) @ GL
        np.testing.assert_allclose(f["transform_matrix"], want, atol=1e-9)
        K = np.asarray(view["K"])
        assert (f.get("fl_x", meta.get("fl_x")), f.get("cx", meta.get("cx"))) == (K[0, 0], K[0, 2] + 0.5)
        assert f["file_path"] in zf.namelist()
    check_point_cloud(zf.read(meta["ply_file_path"]), result, WORLD_FROM_1)


def check_no_file_is_empty(files: dict[str, bytes]) -> None:
    for name, blob in files.items():
        assert len(blob) > 0, name
        if name.endswith((".zip", ".usdz")):
            zf = zipfile.ZipFile(io.BytesIO(blob))
            assert all(zf.getinfo(n).file_size > 0 for n in zf.namelist() if not n.endswith("/")), name
