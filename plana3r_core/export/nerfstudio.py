"""nerfstudio.zip: transforms.json in nerfstudio's data convention, the photos and the point cloud.

    data = nerfstudio_zip(recon)

Layout (`ns-train splatfacto --data <unzipped folder>` reads it as it is):

    transforms.json
    images/view_01.jpg ...      the photos as reconstructed (the intrinsics below are for these pixels)
    pointcloud.ply              export/pointcloud.py, in the world frame below (`ply_file_path`)

Conventions (nerfstudio's "Data conventions" page; docs/api.md, "Exports"):
- camera axes OpenGL / Blender: +X right, +Y up, +Z back (the camera looks along -Z);
- world +Z up: with options.frame `camera`, world = WORLD_FROM_1 · camera 1's OpenCV frame (x right, y down,
  z forward), i.e. +X = camera 1's right, +Y = its viewing direction, +Z = its up; with `gravity`, world =
  the z-up gravity world itself (T_world_from_1, export/frame.py: +Z = up, the floor at z = 0 where its
  height is known). The whole map from camera 1 (`ns_from_1`) is recorded as `applied_transform` (3x4), as
  nerfstudio's own COLMAP converter does, so that `inv(applied_transform)` returns to our frame;
- per frame `transform_matrix` = camera-to-world = ns_from_1 · T_1_from_k · OPENGL_FROM_OPENCV, metres;
- per frame intrinsics `fl_x`, `fl_y`, `cx`, `cy`, `w`, `h` (also at the top when every view shares them),
  `camera_model` "OPENCV" with zero distortion; nerfstudio shoots the ray of pixel (i, j) through (i + 0.5,
  j + 0.5), so its cx, cy = ours + 0.5 (our K puts the centre of the first pixel at 0).
"""

from __future__ import annotations

import io
import json
import zipfile
from typing import Any

import numpy as np

from plana3r_core.export.frame import OPENCV_TO_ZUP, ExportFrame, camera_frame
from plana3r_core.export.images import image_name, write_images
from plana3r_core.export.pointcloud import MAX_POINTS, pointcloud_ply
from plana3r_core.reconstruction import Reconstruction

WORLD_FROM_1 = np.eye(4)
WORLD_FROM_1[:3, :3] = OPENCV_TO_ZUP
"""options.frame `camera`: camera 1's OpenCV frame -> nerfstudio's world (+Z up), -90° about x."""
OPENGL_FROM_OPENCV = np.diag([1.0, -1.0, -1.0, 1.0])
"""Camera axes OpenCV (y down, z forward) <-> OpenGL (y up, z back); its own inverse."""
PIXEL_OFFSET = 0.5
PLY_NAME = "pointcloud.ply"


def ns_from_1(frame: ExportFrame) -> np.ndarray:
    """[4, 4] camera 1's OpenCV frame -> nerfstudio's world in `frame` (WORLD_FROM_1 for `camera`)."""
    W = np.eye(4)
    W[:3, :3] = frame.zup_from_world
    return W @ frame.world_from_1


def transform_matrix(T_1_from_k: np.ndarray, world: np.ndarray = WORLD_FROM_1) -> np.ndarray:
    """nerfstudio's camera-to-world matrix of a view with pose T_1_from_k (world: ns_from_1)."""
    return world @ np.asarray(T_1_from_k, np.float64) @ OPENGL_FROM_OPENCV


def intrinsics(K: np.ndarray, width: int, height: int) -> dict[str, Any]:
    K = np.asarray(K, np.float64)
    return {
        "fl_x": float(K[0, 0]),
        "fl_y": float(K[1, 1]),
        "cx": float(K[0, 2] + PIXEL_OFFSET),
        "cy": float(K[1, 2] + PIXEL_OFFSET),
        "w": int(width),
        "h": int(height),
    }


_NO_DISTORTION = {"k1": 0.0, "k2": 0.0, "p1": 0.0, "p2": 0.0}


def transforms(recon: Reconstruction, frame: ExportFrame | None = None) -> dict[str, Any]:
    """The transforms.json document (recon in camera 1's frame; `frame`: the export frame, default camera)."""
    frame = frame or camera_frame(recon)
    W = ns_from_1(frame)
    frames = [
        {
            "file_path": f"images/{image_name(k)}",
            "transform_matrix": transform_matrix(v.T_1_from_k, W).tolist(),
            **intrinsics(v.K, v.width, v.height),
            **_NO_DISTORTION,
        }
        for k, v in enumerate(recon.views)
    ]
    doc: dict[str, Any] = {"camera_model": "OPENCV"}
    shared = {key: frames[0][key] for key in ("fl_x", "fl_y", "cx", "cy", "w", "h")} if frames else {}
    if frames and all(all(f[key] == val for key, val in shared.items()) for f in frames):
        doc.update(shared)
        doc.update(_NO_DISTORTION)
    doc["frames"] = frames
    doc["ply_file_path"] = PLY_NAME
    doc["applied_transform"] = W[:3].tolist()
    world = (
        "WORLD_FROM_1 @ camera 1 OpenCV frame (+Z up, +Y = camera 1's viewing direction)"
        if frame.name == "camera"
        else frame.describe()
    )
    doc["plana3r"] = {
        "units": "meters",
        **frame.metadata(),
        "world": world,
        "world_from_camera1_opencv": W.tolist(),
        "transform_matrix": "world_from_camera1_opencv @ T_1_from_k @ diag(1, -1, -1, 1) (OpenGL camera)",
        "pixel_centres": "cx, cy = ours + 0.5 (nerfstudio: pixel (i, j) is sampled at (i + 0.5, j + 0.5))",
        "point_cloud_cap": MAX_POINTS,
    }
    return doc


def nerfstudio_zip(recon: Reconstruction, frame: ExportFrame | None = None) -> bytes:
    """nerfstudio.zip (see the module docstring)."""
    frame = frame or camera_frame(recon)
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        text = json.dumps(transforms(recon, frame), indent=2, allow_nan=False)
        zf.writestr("transforms.json", text, compress_type=zipfile.ZIP_DEFLATED)
        ply = pointcloud_ply(recon, frame, axes=frame.zup_from_world)
        # deflate level 1: 0.62x the size; level 6 is 2x slower for 0.63x
        zf.writestr(PLY_NAME, ply, compress_type=zipfile.ZIP_DEFLATED, compresslevel=1)
        write_images(zf, recon)
    return buf.getvalue()
