"""Step 2 of the two-view stage: relative pose (rotation + unit translation direction) from matches, on
COLMAP's estimators (pycolmap).

Method (thresholds are the module constants; docs/twoview.md explains each):

1. Fewer than `MIN_MATCHES` matches: no estimate (`network`).
2. Each view is a COLMAP PINHOLE camera with the K in use. `pycolmap.estimate_relative_pose` (LO-RANSAC on
   the tangent Sampson error, `MAX_ERROR_PX` pixels, confidence `CONFIDENCE`, fixed seed) gives (R, t) and
   its inliers; fewer than `MIN_INLIERS`: no estimate (`network`). `pycolmap.refine_relative_pose` then
   refines (R, t) on those inliers (Ceres, tangent Sampson error).
3. Degeneracy (`auto` mode; `matches` mode keeps the step-2 pose whenever there is one): COLMAP's two-view
   geometry (`pycolmap.estimate_calibrated_two_view_geometry`, same threshold) classifies the pair:
   * `PANORAMIC` (the homography of the matches is a rotation): the translation is ill-posed, the rotation
     is re-fitted with the rotation-only model (bearing vectors, Kabsch) and the translation comes from the
     network (`matches_rotation`). The same photo twice is this case;
   * `DEGENERATE` / `UNDEFINED` (COLMAP found no model with `MIN_INLIERS` inliers): `network`;
   * otherwise, parallax: the median rotation-compensated ray angle of the inliers, in pixels (angle x focal
     length), below `MIN_PARALLAX_PX` means the image motion left after the rotation is at the level of the
     keypoint noise: rotation-only fit, network translation (`matches_rotation`);
   * `PLANAR` / `PLANAR_OR_PANORAMIC` (a homography explains at least `MAX_H_RATIO` of the essential
     matrix's inliers, COLMAP's `max_H_inlier_ratio`): if COLMAP's homography, in normalised coordinates,
     is a rotation up to scale (singular values within `ROTATION_LIKE_H`), rotation-only fit and network
     translation (`matches_rotation`); otherwise one plane, whose calibrated pose is two-fold ambiguous: the
     step-2 pose is kept only if one decomposition of that homography (plane in front of camera 1) agrees
     with it within `PLANAR_AGREE_ROT_DEG` / `PLANAR_AGREE_DIR_DEG`, else the network's pose (`network`).

pycolmap is imported lazily (inside the functions): importing this module does not need it.

Conventions: x2 = R x1 + t (COLMAP's `cam2_from_cam1`, OpenCV's too), i.e. `T_2_from_1`; translations here
are unit directions.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np

from plana3r_core.twoview.match import Matches

log = logging.getLogger(__name__)

MIN_MATCHES = 15  # putative matches needed to try
MIN_INLIERS = 15  # relative-pose inliers needed (COLMAP's min_num_inliers)
MAX_ERROR_PX = 1.0  # RANSAC threshold: tangent Sampson error, pixels of the uploaded images
CONFIDENCE = 0.999  # RANSAC confidence (both estimators)
RANDOM_SEED = 0  # RANSAC seed: same input, same output
MIN_TRIALS = 300  # estimate_relative_pose's minimum LO-RANSAC trials (pycolmap's default 1000 is 3-4x slower)
GEOMETRY_MIN_TRIALS = 100  # estimate_calibrated_two_view_geometry's (COLMAP's TwoViewGeometryOptions default)
GEOMETRY_MAX_TRIALS = 200  # ... at most (COLMAP: 10000): it only classifies; its 7-point F would run longest
TRIALS_MULTIPLIER = 1.0  # dynamic trials x this (COLMAP: 3); real pairs mostly stop at the minimum anyway
MIN_PARALLAX_PX = 1.5  # median rotation-compensated ray angle x focal below this: translation ill-posed
MAX_H_RATIO = 0.8  # H inliers / E inliers at or above this: possibly one plane (COLMAP's max_H_inlier_ratio)
ROTATION_LIKE_H = (
    0.02  # (s1 - s3) / s2 of the normalised homography below this: H is a rotation (|t|/d < 2 %)
)
PLANAR_AGREE_ROT_DEG = 2.0  # pose from E vs a decomposition of COLMAP's homography: rotation difference
PLANAR_AGREE_DIR_DEG = 15.0  # ... and translation-direction difference

SOURCE_MATCHES = "matches"  # rotation and translation direction from the matches
SOURCE_ROTATION = "matches_rotation"  # rotation from the matches, translation from the network
SOURCE_NETWORK = "network"  # the network's pose


@dataclass
class RelativePose:
    """What the matches say about the pose of camera 2 relative to camera 1."""

    source: str  # SOURCE_MATCHES, SOURCE_ROTATION or SOURCE_NETWORK
    reason: str  # why (human-readable; the degenerate case when not SOURCE_MATCHES)
    R: np.ndarray | None = None  # [3, 3] rotation of T_2_from_1 (None for SOURCE_NETWORK)
    t: np.ndarray | None = None  # [3] unit translation of T_2_from_1 (SOURCE_MATCHES only)
    inliers: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))  # [M] mask over the matches
    parallax_deg: float | None = None  # median rotation-compensated ray angle of the inliers
    h_ratio: float | None = None  # inliers within MAX_ERROR_PX of COLMAP's homography / all inliers
    config: str | None = None  # COLMAP's two-view geometry configuration (auto mode), e.g. "CALIBRATED"

    @property
    def num_inliers(self) -> int:
        return int(self.inliers.sum())


def bearings(p: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Normalised image coordinates [M, 3] (z = 1) of pixels p [M, 2]."""
    n = np.linalg.solve(np.asarray(K, np.float64), np.c_[p, np.ones(len(p))].T).T
    return n / n[:, 2:3]


def ray_angles_deg(R: np.ndarray, x1: np.ndarray, x2: np.ndarray) -> np.ndarray:
    """Rotation-compensated angle between the two rays of each correspondence (= triangulation angle)."""
    a = x1 @ R.T
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b = x2 / np.linalg.norm(x2, axis=1, keepdims=True)
    return np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", a, b), -1.0, 1.0)))


def rotation_only(x1: np.ndarray, x2: np.ndarray) -> np.ndarray:
    """R minimising sum |b2 - R b1|^2 over unit bearings (Kabsch), with one re-fit on the consistent rays."""
    b1 = x1 / np.linalg.norm(x1, axis=1, keepdims=True)
    b2 = x2 / np.linalg.norm(x2, axis=1, keepdims=True)

    def fit(m):
        U, _, Vt = np.linalg.svd(b2[m].T @ b1[m])
        return U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt

    R = fit(np.ones(len(b1), bool))
    err = ray_angles_deg(R, x1, x2)
    keep = err <= max(np.median(err) * 3, 1e-6)
    return fit(keep) if keep.sum() >= 3 else R


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    c = float(np.dot(a, b) / max(np.linalg.norm(a) * np.linalg.norm(b), 1e-30))
    return math.degrees(math.acos(min(1.0, max(-1.0, c))))


def _rot_diff_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    return math.degrees(math.acos(min(1.0, max(-1.0, (np.trace(Ra.T @ Rb) - 1) / 2))))


def _planar_agrees(H: np.ndarray, R: np.ndarray, t: np.ndarray, x1: np.ndarray) -> bool:
    """Does one decomposition of H (normalised coordinates), with the plane in front of camera 1, agree
    with the essential matrix's (R, t)?"""
    import cv2

    if not np.isfinite(H).all() or np.abs(H).sum() == 0:
        return False
    _, Rs, ts, ns = cv2.decomposeHomographyMat(H, np.eye(3))
    for Ri, ti, ni in zip(Rs, ts, ns, strict=True):
        if np.median(x1 @ ni[:, 0]) <= 0:  # plane behind camera 1 for most points
            continue
        if np.linalg.norm(ti) < 1e-9:
            continue
        if _rot_diff_deg(Ri, R) <= PLANAR_AGREE_ROT_DEG and _angle_deg(ti[:, 0], t) <= PLANAR_AGREE_DIR_DEG:
            return True
    return False


def colmap_camera(K: np.ndarray):
    """A COLMAP PINHOLE camera with intrinsics K (pixel centres at integers, as everywhere in plana3r: the
    normalised coordinates are the same as with COLMAP's half-pixel convention, since K and the points
    share one grid). The size is only nominal (2 c + 1); nothing here depends on it."""
    import pycolmap

    K = np.asarray(K, np.float64)
    w, h = max(1, round(2 * K[0, 2] + 1)), max(1, round(2 * K[1, 2] + 1))
    return pycolmap.Camera(model="PINHOLE", width=w, height=h, params=[K[0, 0], K[1, 1], K[0, 2], K[1, 2]])


def _ransac_options(opts, min_trials: int) -> None:
    opts.max_error = MAX_ERROR_PX
    opts.confidence = CONFIDENCE
    opts.random_seed = RANDOM_SEED
    opts.min_num_trials = min_trials
    opts.dyn_num_trials_multiplier = TRIALS_MULTIPLIER
    opts.num_threads = 1


def _relative_pose(cam1, p1: np.ndarray, cam2, p2: np.ndarray):
    """(R, unit t, inlier mask) from LO-RANSAC + refinement on its inliers, or (None, None, mask)."""
    import pycolmap

    ransac = pycolmap.RANSACOptions()
    _ransac_options(ransac, MIN_TRIALS)
    est = pycolmap.estimate_relative_pose(cam1, p1, cam2, p2, ransac)
    if est is None:
        return None, None, np.zeros(len(p1), bool)
    inl = np.asarray(est["inlier_mask"], bool).ravel()
    pose = est["cam2_from_cam1"]
    if inl.sum() >= MIN_INLIERS:
        ref = pycolmap.refine_relative_pose(pose, cam1, p1, cam2, p2, inl)
        if ref is not None:
            pose = ref["cam2_from_cam1"]
    R = np.asarray(pose.rotation.matrix(), np.float64)
    t = np.asarray(pose.translation, np.float64).ravel()
    n = float(np.linalg.norm(t))
    return R, (t / n if n > 0 else t), inl


def two_view_geometry(cam1, p1: np.ndarray, cam2, p2: np.ndarray):
    """COLMAP's two-view geometry of the putative matches (configuration, H, pose from the chosen model)."""
    import pycolmap

    opts = pycolmap.TwoViewGeometryOptions()
    opts.min_num_inliers = MIN_INLIERS
    opts.max_H_inlier_ratio = MAX_H_RATIO
    opts.compute_relative_pose = True
    opts.detect_watermark = False  # a translation in the image border is a watermark in internet photos
    _ransac_options(opts.ransac, GEOMETRY_MIN_TRIALS)
    opts.ransac.max_num_trials = GEOMETRY_MAX_TRIALS
    idx = np.repeat(np.arange(len(p1), dtype=np.uint32)[:, None], 2, axis=1)
    return pycolmap.estimate_calibrated_two_view_geometry(cam1, p1, cam2, p2, idx, opts)


def _config_name(config) -> str:
    """The name of a TwoViewGeometryConfiguration (pycolmap 4.2.1 returns it as an int)."""
    import pycolmap

    return pycolmap.TwoViewGeometryConfiguration(int(config)).name


def _h_ratio(H: np.ndarray, p1: np.ndarray, p2: np.ndarray, inl: np.ndarray) -> float | None:
    """Share of the pose inliers that COLMAP's homography maps within MAX_ERROR_PX (image 1 -> image 2)."""
    if H is None or not np.isfinite(H).all() or np.abs(H).sum() == 0 or not inl.any():
        return None
    q = np.c_[p1[inl], np.ones(int(inl.sum()))] @ np.asarray(H, np.float64).T
    with np.errstate(divide="ignore", invalid="ignore"):
        err = np.linalg.norm(q[:, :2] / q[:, 2:3] - p2[inl], axis=1)
    return float(np.mean(err <= MAX_ERROR_PX))


def estimate_pose(matches: Matches, K1: np.ndarray, K2: np.ndarray, mode: str = "auto") -> RelativePose:
    """Relative pose from matches; `mode` "auto" applies the degeneracy rules, "matches" only the failure
    rules (see the module docstring)."""
    M = len(matches)
    none = np.zeros(M, bool)
    if M < MIN_MATCHES:
        return RelativePose(SOURCE_NETWORK, f"too few matches ({M} < {MIN_MATCHES})", inliers=none)
    p1, p2 = np.ascontiguousarray(matches.p1, np.float64), np.ascontiguousarray(matches.p2, np.float64)
    cam1, cam2 = colmap_camera(K1), colmap_camera(K2)
    R, t, inl = _relative_pose(cam1, p1, cam2, p2)
    if R is None or inl.sum() < MIN_INLIERS:
        return RelativePose(
            SOURCE_NETWORK, f"too few inliers ({int(inl.sum())} < {MIN_INLIERS})", inliers=none
        )
    x1, x2 = bearings(p1, K1), bearings(p2, K2)
    f = 0.25 * (K1[0, 0] + K1[1, 1] + K2[0, 0] + K2[1, 1])
    parallax = float(np.median(ray_angles_deg(R, x1[inl], x2[inl])))
    out = RelativePose(SOURCE_MATCHES, "essential matrix", R, t, inl, parallax)
    if mode == "matches":
        return out
    geo = two_view_geometry(cam1, p1, cam2, p2)
    config = _config_name(geo.config)
    out.config = config
    out.h_ratio = _h_ratio(geo.H, p1, p2, inl)
    parallax_px = math.radians(parallax) * f
    if config == "PANORAMIC":
        out.R, out.t, out.source = rotation_only(x1[inl], x2[inl]), None, SOURCE_ROTATION
        out.reason = (
            f"panoramic (COLMAP two-view geometry: the homography is a rotation; median parallax "
            f"{parallax_px:.2f} px): translation ill-posed"
        )
        return out
    if config in ("DEGENERATE", "UNDEFINED"):
        out.R, out.t, out.source = None, None, SOURCE_NETWORK
        out.reason = f"degenerate (COLMAP two-view geometry: no model with {MIN_INLIERS} inliers)"
        return out
    if parallax_px < MIN_PARALLAX_PX:
        out.R, out.t = rotation_only(x1[inl], x2[inl]), None
        out.source = SOURCE_ROTATION
        out.reason = (
            f"low parallax (median {parallax_px:.2f} px < {MIN_PARALLAX_PX} px): translation ill-posed"
        )
        return out
    if config in ("PLANAR", "PLANAR_OR_PANORAMIC"):
        Hn = np.linalg.inv(K2) @ np.asarray(geo.H, np.float64) @ np.asarray(K1, np.float64)  # normalised
        sv = np.linalg.svd(Hn, compute_uv=False) if np.isfinite(Hn).all() else np.array([1.0, 0.0, 0.0])
        ratio = "" if out.h_ratio is None else f" ({out.h_ratio:.2f} of the inliers)"
        if sv[1] > 0 and (sv[0] - sv[2]) / sv[1] < ROTATION_LIKE_H:  # the homography of a rotation
            out.R, out.t, out.source = rotation_only(x1[inl], x2[inl]), None, SOURCE_ROTATION
            out.reason = f"planar (COLMAP){ratio}, its homography is a rotation: translation ill-posed"
            return out
        if _planar_agrees(Hn, R, t, x1[inl]):
            out.reason = f"planar (COLMAP){ratio}; a decomposition of its homography agrees with E"
            return out
        out.R, out.t, out.source = None, None, SOURCE_NETWORK
        out.reason = f"planar ambiguity (COLMAP){ratio}: its homography disagrees with E"
    return out
