"""colmap.zip: the cameras, poses and matched points as a COLMAP sparse model, written with pycolmap.

    data = colmap_zip(recon)

Layout (opens as it is in `colmap gui` / `colmap model_converter` and nerfstudio's COLMAP loader):

    images/view_01.jpg ...      the photos as reconstructed (the K below is for these pixels), view 1 first
    sparse/0/cameras.bin ...    COLMAP binary model (cameras, images, points3D, rigs, frames)
    sparse/0/cameras.txt ...    the same model in COLMAP's text format, beside it
    README.txt                  the world frame of this model in words, and world_from_camera1
    plana3r_frame.json          the same, machine-readable (export/frame.py's `metadata`)

Conventions (docs/api.md, "Exports"):
- one PINHOLE camera per view, `camera_id = image_id = k + 1`, params fx, fy, cx + 0.5, cy + 0.5: COLMAP puts
  the origin of pixel coordinates at the top-left corner of the image (the centre of the first pixel is
  (0.5, 0.5)); our K has it at the centre of the first pixel;
- world = camera 1's OpenCV frame (metres), or with options.frame `gravity` the z-up gravity world
  (T_world_from_1 applied, export/frame.py); each image's `cam_from_world` = inv(T_world_from_k) (camera 1's
  frame: inv(T_1_from_k)), stored by COLMAP as the quaternion (qw, qx, qy, qz) and translation of
  world -> camera;
- points3D: the two-view stage's inlier matches of every adjacent pair
  (`ViewResult.extras["twoview_matches"]`), joined into tracks where a keypoint of view k is matched both to
  view k-1 and to view k+1, re-triangulated (linear, all observations) with the final poses, kept when in
  front of every observing camera with every reprojection error below MAX_REPROJ_PX, coloured with the mean
  of the photos at their observations. A pair whose pose did not come from the matches contributes no
  points.
"""

from __future__ import annotations

import io
import json
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from plana3r_core.export.frame import ExportFrame, camera_frame
from plana3r_core.export.images import image_name, write_images
from plana3r_core.reconstruction import Reconstruction, ViewResult

MAX_REPROJ_PX = 2.0
COLMAP_PIXEL_OFFSET = (
    0.5  # COLMAP pixel coordinates = ours + 0.5 (corner origin vs. first-pixel-centre origin)
)


@dataclass
class Tracks:
    """Matched points across the views, in our conventions (pixel centres at integers, camera 1 frame)."""

    keypoints: list[np.ndarray]  # per view [n_k, 2] pixels of its matched keypoints
    xyz: np.ndarray  # [P, 3] metres, the frame of the views' poses (camera 1's, or the export world)
    rgb: np.ndarray  # [P, 3] uint8
    observations: list[list[tuple[int, int]]]  # per point: (view index, keypoint index in that view)


def _cam_from_1(view: ViewResult) -> np.ndarray:
    return np.linalg.inv(np.asarray(view.T_1_from_k, np.float64))


def _projections(views: list[ViewResult]) -> np.ndarray:
    """[N, 3, 4] P_k = K_k [R | t] (camera 1 -> pixels of view k)."""
    return np.stack([np.asarray(v.K, np.float64) @ _cam_from_1(v)[:3] for v in views])


def _keypoint_index(
    keypoints: list[list[np.ndarray]], lookup: list[dict], k: int, px: np.ndarray
) -> np.ndarray:
    """Indices of pixels `px` among view k's keypoints (added when new; the same SIFT keypoint seen by two
    pairs has the same coordinates, since each image is detected the same way for both)."""
    out = np.empty(len(px), np.int64)
    for i, p in enumerate(np.asarray(px, np.float64)):
        key = (round(float(p[0]), 3), round(float(p[1]), 3))
        if key not in lookup[k]:
            lookup[k][key] = len(keypoints[k])
            keypoints[k].append(p)
        out[i] = lookup[k][key]
    return out


def _find(parent: dict, a):
    while parent.setdefault(a, a) != a:
        parent[a] = parent[parent[a]]
        a = parent[a]
    return a


def _raw_tracks(recon: Reconstruction) -> tuple[list[np.ndarray], list[list[tuple[int, int]]]]:
    """Keypoints per view and tracks (one observation per view at most) from the pairs' inlier matches."""
    n = len(recon.views)
    keypoints: list[list[np.ndarray]] = [[] for _ in range(n)]
    lookup: list[dict] = [{} for _ in range(n)]
    parent: dict = {}
    for k in range(1, n):
        m = recon.views[k].extras.get("twoview_matches")
        if not m or len(m["pixels_1"]) == 0:
            continue
        ia = _keypoint_index(keypoints, lookup, k - 1, m["pixels_1"])
        ib = _keypoint_index(keypoints, lookup, k, m["pixels_2"])
        for a, b in zip(ia, ib, strict=True):
            ra, rb = _find(parent, (k - 1, int(a))), _find(parent, (k, int(b)))
            if ra != rb:
                parent[ra] = rb
    groups: dict = {}
    for node in list(parent):
        groups.setdefault(_find(parent, node), []).append(node)
    tracks = []
    for members in groups.values():
        seen: dict[int, int] = {}
        for view, idx in sorted(members):
            seen.setdefault(view, idx)  # a view matched twice inconsistently keeps its first keypoint
        if len(seen) >= 2:
            tracks.append(sorted(seen.items()))
    kp = [np.array(k, np.float64).reshape(-1, 2) for k in keypoints]
    return kp, sorted(tracks)


def _triangulate(P: np.ndarray, obs: list[tuple[int, int]], keypoints: list[np.ndarray]) -> np.ndarray:
    """Linear (DLT) triangulation of one track; homogeneous rows normalised per observation."""
    rows = []
    for view, idx in obs:
        u, v = keypoints[view][idx]
        for r in (u * P[view][2] - P[view][0], v * P[view][2] - P[view][1]):
            rows.append(r / max(np.linalg.norm(r), 1e-12))
    _, _, vt = np.linalg.svd(np.asarray(rows))
    X = vt[-1]
    return X[:3] / X[3] if abs(X[3]) > 1e-12 else np.full(3, np.nan)


def reprojection_errors(P: np.ndarray, X: np.ndarray, obs, keypoints) -> tuple[np.ndarray, np.ndarray]:
    """Per observation: pixel error and depth of the point in that camera."""
    err, z = [], []
    for view, idx in obs:
        x = P[view] @ np.append(X, 1.0)
        z.append(x[2])
        err.append(np.linalg.norm(x[:2] / x[2] - keypoints[view][idx]) if x[2] > 0 else np.inf)
    return np.asarray(err), np.asarray(z)


def build_tracks(recon: Reconstruction) -> Tracks:
    """The matched points of the reconstruction as tracks, triangulated with its final poses."""
    keypoints, raw = _raw_tracks(recon)
    P = _projections(recon.views)
    xyz, rgb, kept = [], [], []
    for obs in raw:
        X = _triangulate(P, obs, keypoints)
        if not np.isfinite(X).all():
            continue
        err, z = reprojection_errors(P, X, obs, keypoints)
        if (z <= 0).any() or not (err < MAX_REPROJ_PX).all():
            continue
        colours = []
        for view, idx in obs:
            im = recon.views[view].image
            u, v = np.clip(np.rint(keypoints[view][idx]).astype(int), 0, [im.shape[1] - 1, im.shape[0] - 1])
            colours.append(im[v, u, :3].astype(np.float64))
        xyz.append(X)
        rgb.append(np.rint(np.mean(colours, 0)).astype(np.uint8))
        kept.append(obs)
    return Tracks(
        keypoints, np.array(xyz, np.float64).reshape(-1, 3), np.array(rgb, np.uint8).reshape(-1, 3), kept
    )


def pinhole_params(K: np.ndarray) -> list[float]:
    """COLMAP PINHOLE parameters (fx, fy, cx, cy) of our K."""
    K = np.asarray(K, np.float64)
    return [K[0, 0], K[1, 1], K[0, 2] + COLMAP_PIXEL_OFFSET, K[1, 2] + COLMAP_PIXEL_OFFSET]


def build_reconstruction(recon: Reconstruction, tracks: Tracks | None = None):
    """The pycolmap.Reconstruction of `recon` (cameras, registered images, points3D with tracks)."""
    import pycolmap

    tracks = build_tracks(recon) if tracks is None else tracks
    rec = pycolmap.Reconstruction()
    for k, view in enumerate(recon.views):
        cam = pycolmap.Camera(
            model="PINHOLE", width=int(view.width), height=int(view.height),
            params=pinhole_params(view.K), camera_id=k + 1,
        )  # fmt: skip
        rec.add_camera_with_trivial_rig(cam)
        image = pycolmap.Image(
            name=image_name(k), keypoints=tracks.keypoints[k] + COLMAP_PIXEL_OFFSET, camera_id=k + 1,
            image_id=k + 1,
        )  # fmt: skip
        rec.add_image_with_trivial_frame(image, pycolmap.Rigid3d(_cam_from_1(view)[:3]))
    for X, colour, obs in zip(tracks.xyz, tracks.rgb, tracks.observations, strict=True):
        track = pycolmap.Track([pycolmap.TrackElement(view + 1, idx) for view, idx in obs])
        rec.add_point3D(X, track, colour)
    rec.update_point_3d_errors()
    return rec


def readme(frame: ExportFrame) -> str:
    """README.txt of colmap.zip: the world frame of the model (COLMAP's files have no place for it)."""
    return "\n".join(
        [
            "Plana3R COLMAP export (sparse/0: binary and text; images/: the photos the cameras are for).",
            f"World frame: {frame.label} (options.frame = {frame.name}): {frame.describe()}.",
            "Each image's cam_from_world maps this world to that camera (COLMAP's OpenCV camera axes).",
            frame.matrix_comment(),
            "Machine-readable: plana3r_frame.json. Conventions: docs/api.md, 'Exports for other tools'.",
            "",
        ]
    )


def colmap_zip(recon: Reconstruction, frame: ExportFrame | None = None) -> bytes:
    """colmap.zip (see the module docstring); `recon` in camera 1's frame, written in `frame`'s world."""
    frame = frame or camera_frame(recon)
    recon = frame.apply(recon)
    rec = build_reconstruction(recon)
    buf = io.BytesIO()
    with tempfile.TemporaryDirectory(prefix="plana3r-colmap-") as d, zipfile.ZipFile(buf, "w") as zf:
        for fmt in ("binary", "text"):
            out = Path(d) / fmt
            out.mkdir()
            getattr(rec, f"write_{fmt}")(str(out))
            for path in sorted(out.iterdir()):
                zf.write(path, f"sparse/0/{path.name}", compress_type=zipfile.ZIP_DEFLATED)
        write_images(zf, recon)
        zf.writestr("README.txt", readme(frame), compress_type=zipfile.ZIP_DEFLATED)
        meta = json.dumps(frame.metadata(), indent=2, allow_nan=False)
        zf.writestr("plana3r_frame.json", meta, compress_type=zipfile.ZIP_DEFLATED)
    return buf.getvalue()
