"""Step 2 of the two-view stage: relative pose (rotation + unit translation direction) from matches.

Method (thresholds are the module constants; docs/twoview.md explains each):

1. Fewer than `MIN_MATCHES` matches: no estimate (`network`).
2. Essential matrix with the known intrinsics on normalised coordinates, `cv2.USAC_MAGSAC` (threshold
   `RANSAC_PX` pixels, confidence `CONFIDENCE`); `cv2.recoverPose` picks the (R, t) in front of both cameras.
   Fewer than `MIN_INLIERS` inliers after cheirality: no estimate (`network`).
3. R and t are refined on those inliers by minimising the Sampson error (pixels, soft-L1 robust loss,
   `scipy.optimize.least_squares`), t kept unit-norm.
4. Degeneracy rules (`auto` mode; `matches` mode keeps the E pose whenever step 2 succeeded):
   * parallax: the median rotation-compensated ray angle of the inliers, in pixels (angle x focal length),
     below `MIN_PARALLAX_PX` means the rotation-compensated image motion is at the level of the keypoint
     noise, so the translation is ill-posed (near pure rotation, or no motion): the rotation is re-fitted
     with the rotation-only model (bearing vectors, Kabsch) and the translation comes from the network
     (`matches_rotation`);
   * homography: when a homography (USAC_MAGSAC, same threshold) has at least `MAX_H_RATIO` times the
     essential matrix's inliers, either the camera (nearly) only rotated or the matches come from one plane.
     If the homography in normalised coordinates is a rotation up to scale (its singular values agree
     within `ROTATION_LIKE_H`), the translation is ill-posed: rotation-only fit, network translation
     (`matches_rotation`).  Otherwise, one plane: its calibrated pose is two-fold ambiguous, and the E pose is
     kept only if one of the homography's decompositions (with the plane
     in front of camera 1) agrees with it within `PLANAR_AGREE_ROT_DEG` / `PLANAR_AGREE_DIR_DEG`; otherwise
     the network's pose is used (`network`).

Conventions: OpenCV's x2 = R x1 + t, i.e. `T_2_from_1`; translations here are unit directions.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np

from plana3r_core.twoview.match import Matches

log = logging.getLogger(__name__)

MIN_MATCHES = 15  # putative matches needed to try
MIN_INLIERS = 15  # E inliers after cheirality (COLMAP's min_num_inliers)
RANSAC_PX = 1.0  # MAGSAC threshold, pixels (of the uploaded images)
CONFIDENCE = 0.999
CHEIRALITY_DISTANCE = 1e4  # recoverPose: points farther than this (unit baseline) count as at infinity
MIN_PARALLAX_PX = 1.5  # median rotation-compensated ray angle x focal below this: translation ill-posed
MAX_H_RATIO = 0.8  # H inliers / E inliers at or above this: possibly one plane (COLMAP's max_H_inlier_ratio)
ROTATION_LIKE_H = (
    0.02  # (s1 - s3) / s2 of the normalised homography below this: H is a rotation (|t|/d < 2 %)
)
PLANAR_AGREE_ROT_DEG = 2.0  # E pose vs a homography decomposition: rotation difference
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
    h_ratio: float | None = None  # homography inliers / essential inliers

    @property
    def num_inliers(self) -> int:
        return int(self.inliers.sum())


def bearings(p: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Normalised image coordinates [M, 3] (z = 1) of pixels p [M, 2]."""
    n = np.linalg.solve(np.asarray(K, np.float64), np.c_[p, np.ones(len(p))].T).T
    return n / n[:, 2:3]


def _skew(t: np.ndarray) -> np.ndarray:
    return np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])


def sampson_px(R: np.ndarray, t: np.ndarray, x1: np.ndarray, x2: np.ndarray, f: float) -> np.ndarray:
    """Sampson distances (pixels, focal f) of normalised correspondences under E = [t]x R."""
    E = _skew(t) @ R
    Ex1 = x1 @ E.T
    Etx2 = x2 @ E
    num = np.einsum("ij,ij->i", x2, Ex1)
    den = Ex1[:, 0] ** 2 + Ex1[:, 1] ** 2 + Etx2[:, 0] ** 2 + Etx2[:, 1] ** 2
    return f * num / np.sqrt(np.maximum(den, 1e-30))


def _rodrigues(w: np.ndarray) -> np.ndarray:
    th = float(np.linalg.norm(w))
    if th < 1e-12:
        return np.eye(3) + _skew(w)
    k = _skew(w / th)
    return np.eye(3) + math.sin(th) * k + (1 - math.cos(th)) * (k @ k)


def refine_sampson(R0: np.ndarray, t0: np.ndarray, x1: np.ndarray, x2: np.ndarray, f: float):
    """(R, t) minimising the robust (soft-L1, scale RANSAC_PX) Sampson error; t stays unit-norm."""
    from scipy.optimize import least_squares

    t0 = t0 / np.linalg.norm(t0)
    e1 = np.cross(t0, [1.0, 0, 0] if abs(t0[0]) < 0.9 else [0, 1.0, 0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(t0, e1)

    def unpack(p):
        t = t0 + p[3] * e1 + p[4] * e2
        return _rodrigues(p[:3]) @ R0, t / np.linalg.norm(t)

    res = least_squares(
        lambda p: sampson_px(*unpack(p), x1, x2, f), np.zeros(5), loss="soft_l1", f_scale=RANSAC_PX,
        method="trf", x_scale=1e-2, max_nfev=50,
    )  # fmt: skip
    return unpack(res.x)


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


def _homography(x1: np.ndarray, x2: np.ndarray, thr: float):
    import cv2

    try:
        H, mask = cv2.findHomography(x1[:, :2], x2[:, :2], cv2.USAC_MAGSAC, thr, confidence=CONFIDENCE)
    except cv2.error as err:
        log.debug("homography failed: %s", err)
        return None, 0
    if H is None or mask is None:
        return None, 0
    return H, int(mask.sum())


def _planar_agrees(H: np.ndarray, R: np.ndarray, t: np.ndarray, x1: np.ndarray) -> bool:
    """Does one decomposition of H (normalised coordinates), with the plane in front of camera 1, agree
    with the essential matrix's (R, t)?"""
    import cv2

    _, Rs, ts, ns = cv2.decomposeHomographyMat(H, np.eye(3))
    for Ri, ti, ni in zip(Rs, ts, ns, strict=True):
        if np.median(x1 @ ni[:, 0]) <= 0:  # plane behind camera 1 for most points
            continue
        if np.linalg.norm(ti) < 1e-9:
            continue
        if _rot_diff_deg(Ri, R) <= PLANAR_AGREE_ROT_DEG and _angle_deg(ti[:, 0], t) <= PLANAR_AGREE_DIR_DEG:
            return True
    return False


def _essential(x1: np.ndarray, x2: np.ndarray, thr: float):
    """(R, t, inlier mask) after MAGSAC + cheirality, or None."""
    import cv2

    try:
        E, mask = cv2.findEssentialMat(
            x1[:, :2], x2[:, :2], np.eye(3), method=cv2.USAC_MAGSAC, prob=CONFIDENCE, threshold=thr
        )
        if E is None or mask is None or E.shape[0] < 3 or E.shape[1] != 3:
            return None
        # a large distance threshold: far points (depth > 50 baselines, OpenCV's default) stay inliers
        n, R, t, mask, _ = cv2.recoverPose(
            E[:3], x1[:, :2], x2[:, :2], np.eye(3), distanceThresh=CHEIRALITY_DISTANCE, mask=mask.copy()
        )
    except cv2.error as err:
        log.debug("essential matrix failed: %s", err)
        return None
    return R, t[:, 0], mask.ravel() > 0


def estimate_pose(matches: Matches, K1: np.ndarray, K2: np.ndarray, mode: str = "auto") -> RelativePose:
    """Relative pose from matches; `mode` "auto" applies the degeneracy rules, "matches" only the failure
    rules (see the module docstring)."""
    M = len(matches)
    none = np.zeros(M, bool)
    if M < MIN_MATCHES:
        return RelativePose(SOURCE_NETWORK, f"too few matches ({M} < {MIN_MATCHES})", inliers=none)
    x1, x2 = bearings(matches.p1, K1), bearings(matches.p2, K2)
    f = 0.25 * (K1[0, 0] + K1[1, 1] + K2[0, 0] + K2[1, 1])
    est = _essential(x1, x2, RANSAC_PX / f)
    if est is None or est[2].sum() < MIN_INLIERS:
        n = 0 if est is None else int(est[2].sum())
        return RelativePose(SOURCE_NETWORK, f"too few inliers ({n} < {MIN_INLIERS})", inliers=none)
    R, t, inl = est
    R, t = refine_sampson(R, t, x1[inl], x2[inl], f)
    parallax = float(np.median(ray_angles_deg(R, x1[inl], x2[inl])))
    H, h_inl = _homography(x1, x2, RANSAC_PX / f)
    h_ratio = h_inl / max(int(inl.sum()), 1)
    out = RelativePose(SOURCE_MATCHES, "essential matrix", R, t, inl, parallax, h_ratio)
    if mode == "matches":
        return out
    parallax_px = math.radians(parallax) * f
    if parallax_px < MIN_PARALLAX_PX:
        out.R, out.t = rotation_only(x1[inl], x2[inl]), None
        out.source = SOURCE_ROTATION
        out.reason = (
            f"low parallax (median {parallax_px:.2f} px < {MIN_PARALLAX_PX} px): translation ill-posed"
        )
        return out
    if H is not None and h_ratio >= MAX_H_RATIO:
        sv = np.linalg.svd(H, compute_uv=False)
        if (sv[0] - sv[2]) / sv[1] < ROTATION_LIKE_H:  # panoramic: the homography of a pure rotation
            out.R, out.t, out.source = rotation_only(x1[inl], x2[inl]), None, SOURCE_ROTATION
            out.reason = (
                f"homography explains {h_ratio:.2f} of the inliers and is a rotation: translation ill-posed"
            )
            return out
        if _planar_agrees(H, R, t, x1[inl]):
            out.reason = f"homography explains {h_ratio:.2f} of the inliers; its decomposition agrees with E"
            return out
        out.R, out.t, out.source = None, None, SOURCE_NETWORK
        out.reason = (
            f"planar ambiguity: homography explains {h_ratio:.2f} of the inliers and disagrees with E"
        )
    return out
