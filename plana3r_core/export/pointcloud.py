"""pointcloud.ply: every valid depth pixel of every view as a coloured point, binary little-endian.

    data = pointcloud_ply(recon)                      # camera 1's OpenCV frame (x right, y down, z forward)
    data = pointcloud_ply(recon, frame)               # the export frame's world (options.frame)
    data = pointcloud_ply(recon, frame, axes=A)       # then rotated by A (nerfstudio.zip: its +Z-up axes)

The depth is the per-view depth map we deliver (`ViewResult.plane_depth`, `views/{k}/depth.png`: z-depth
from the refitted planes, 0 = none). A pixel (u, v) of view k with depth z > 0 becomes X_k = z · K_k⁻¹ (u,
v, 1)ᵀ (pixel centres at integer coordinates), then X_1 = T_1_from_k X_k. Properties per vertex: x, y, z
(float, metres), red, green, blue (the photo at that pixel), plane_id (int, the view's `labels` there: 0 =
non-planar), view (uchar, 0-based), u, v (ushort, the pixel it came from).

At most MAX_POINTS points: when the views hold more valid pixels, each view keeps its share
(MAX_POINTS · its valid pixels / all valid pixels), taken evenly spaced in row-major pixel order.
"""

from __future__ import annotations

import numpy as np

from plana3r_core.export.frame import ExportFrame, ascii_line
from plana3r_core.reconstruction import Reconstruction, ViewResult

MAX_POINTS = 1_000_000

VERTEX = np.dtype(
    [
        ("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1"),
        ("plane_id", "<i4"), ("view", "u1"), ("u", "<u2"), ("v", "<u2"),
    ]
)  # fmt: skip
_PLY_TYPES = {"<f4": "float", "u1": "uchar", "<i4": "int", "<u2": "ushort"}


def _valid(view: ViewResult) -> np.ndarray:
    d = view.plane_depth if view.plane_depth is not None else view.depth
    d = np.asarray(d)
    return np.flatnonzero(np.isfinite(d) & (d > 0))


def view_points(view: ViewResult, pixels: np.ndarray) -> np.ndarray:
    """[M] VERTEX records of view `view` at flat pixel indices `pixels` (camera 1 frame)."""
    d = np.asarray(view.plane_depth if view.plane_depth is not None else view.depth, np.float64)
    v, u = np.divmod(pixels, view.width)
    z = d.reshape(-1)[pixels]
    T = np.asarray(view.T_1_from_k, np.float64)
    M = T[:3, :3] @ np.linalg.inv(np.asarray(view.K, np.float64))  # pixel (u, v, 1) -> camera-1 ray
    out = np.zeros(len(pixels), VERTEX)
    uf, vf = u.astype(np.float64), v.astype(np.float64)
    for i, name in enumerate(("x", "y", "z")):  # elementwise: a [M, 3] @ [3, 3] matmul is far slower
        out[name] = (M[i, 0] * uf + M[i, 1] * vf + M[i, 2]) * z + T[i, 3]
    rgb = np.asarray(view.image)[..., :3].reshape(-1, 3)[pixels]
    out["red"], out["green"], out["blue"] = rgb.T
    if view.labels is not None:
        out["plane_id"] = np.asarray(view.labels).reshape(-1)[pixels]
    out["view"] = view.index
    out["u"], out["v"] = u, v
    return out


def points(recon: Reconstruction, max_points: int = MAX_POINTS) -> np.ndarray:
    """All views' points (VERTEX records), subsampled to at most `max_points`."""
    valid = [_valid(v) for v in recon.views]
    total = sum(len(p) for p in valid)
    parts = []
    for view, px in zip(recon.views, valid, strict=True):
        if total > max_points:
            keep = int(max_points * len(px) // total)
            px = px[np.linspace(0, len(px) - 1, keep).round().astype(np.int64)] if keep else px[:0]
        parts.append(view_points(view, px))
    return np.concatenate(parts) if parts else np.zeros(0, VERTEX)


def ply_bytes(verts: np.ndarray, comment: str) -> bytes:
    header = ["ply", "format binary_little_endian 1.0", f"comment {comment}", f"element vertex {len(verts)}"]
    header += [f"property {_PLY_TYPES[VERTEX[name].str.replace('|', '')]} {name}" for name in VERTEX.names]
    header.append("end_header")
    return ("\n".join(header) + "\n").encode("ascii") + np.ascontiguousarray(verts, VERTEX).tobytes()


def pointcloud_ply(
    recon: Reconstruction,
    frame: ExportFrame | None = None,
    max_points: int = MAX_POINTS,
    axes: np.ndarray | None = None,
) -> bytes:
    """pointcloud.ply (see the module docstring): the points in `frame`'s world (default camera 1's frame),
    then rotated by `axes` ([3, 3], e.g. nerfstudio's +Z-up axes); the comment line names the frame."""
    verts = points(recon, max_points)
    where = "camera 1 OpenCV frame (x right, y down, z forward)"
    W = np.eye(4) if frame is None else np.asarray(frame.world_from_1, np.float64).copy()
    if axes is not None:
        W[:3] = np.asarray(axes, np.float64) @ W[:3]
    if not np.array_equal(W, np.eye(4)):
        X = [verts[c].astype(np.float64) for c in ("x", "y", "z")]
        for i, c in enumerate(("x", "y", "z")):  # elementwise (see view_points)
            verts[c] = W[i, 0] * X[0] + W[i, 1] * X[1] + W[i, 2] * X[2] + W[i, 3]
        where = "world = world_from_1 @ camera 1 OpenCV frame, world_from_1 = " + str(W[:3].round(6).tolist())
    if frame is not None and frame.name != "camera":
        where += (
            f" ({frame.describe().removesuffix(', metres')}"
            + (", then rotated by axes" if axes is not None else "")
            + ")"
        )
    return ply_bytes(verts, ascii_line(f"Plana3R point cloud: {where}, metres; u v = source pixel of view"))
