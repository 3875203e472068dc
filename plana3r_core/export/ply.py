"""primitives.ply: every primitive as a rectangle (4 vertices, 2 triangles), binary little-endian.

Coordinates are camera 1's OpenCV frame in metres (no axis flip), or with options.frame `gravity` the z-up
gravity world (export/frame.py); the header's first comment names the frame.  Vertex colour = the palette
colour of (primitive index + 1), so neighbouring primitives are told apart; faces carry the primitive
index, its plane instance id (0 = none) and its source view.
"""

from __future__ import annotations

import numpy as np

from plana3r_core.export.frame import ExportFrame, ascii_line
from plana3r_core.export.rectangles import rectangle_arrays, rectangle_corners
from plana3r_core.planes import palette
from plana3r_core.primitives import Primitives

VERTEX = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1")])
FACE = np.dtype([("n", "u1"), ("v", "<i4", (3,)), ("primitive", "<i4"), ("plane_id", "<i4"), ("view", "<i4")])


def ply_bytes(
    prims: Primitives, primitive_plane: np.ndarray | None = None, frame: ExportFrame | None = None
) -> bytes:
    """`prims` are in camera 1's frame; `frame` (default: that frame) moves them into its world."""
    comments = ["Plana3R primitives: camera 1 OpenCV frame (x right, y down, z forward), metres"]
    if frame is not None and frame.name != "camera":
        prims = frame.move_primitives(prims)
        comments = [ascii_line(f"Plana3R primitives: {frame.describe()}"), frame.matrix_comment()]
    P = len(prims)
    V = rectangle_corners(*rectangle_arrays(prims)).reshape(-1, 3)
    verts = np.zeros(4 * P, VERTEX)
    verts["x"], verts["y"], verts["z"] = V[:, 0], V[:, 1], V[:, 2]
    col = np.repeat(palette.colours(np.arange(1, P + 1)), 4, axis=0) if P else np.zeros((0, 3), np.uint8)
    verts["red"], verts["green"], verts["blue"] = col[:, 0], col[:, 1], col[:, 2]
    faces = np.zeros(2 * P, FACE)
    base = 4 * np.arange(P)[:, None]
    faces["n"] = 3
    faces["v"] = np.concatenate([base + [0, 1, 2], base + [0, 2, 3]], 1).reshape(-1, 3)
    faces["primitive"] = np.repeat(np.arange(P), 2)
    ids = np.zeros(P, np.int64) if primitive_plane is None else np.asarray(primitive_plane, np.int64)
    if ids.shape != (P,):
        raise ValueError(f"primitive_plane has shape {ids.shape}, expected ({P},)")
    faces["plane_id"] = np.repeat(ids, 2)
    faces["view"] = np.repeat(prims.view.cpu().numpy(), 2)
    header = "\n".join(
        [
            "ply",
            "format binary_little_endian 1.0",
            *(f"comment {c}" for c in comments),
            "comment each rectangle = 4 vertices (CCW seen from its normal side) + 2 triangles",
            f"element vertex {4 * P}",
            "property float x",
            "property float y",
            "property float z",
            "property uchar red",
            "property uchar green",
            "property uchar blue",
            f"element face {2 * P}",
            "property list uchar int vertex_indices",
            "property int primitive",
            "property int plane_id",
            "property int view",
            "end_header",
        ]
    )
    return (header + "\n").encode("ascii") + verts.tobytes() + faces.tobytes()
