"""The two-view stage for one adjacent pair (a, b): match -> pose -> scale, with the fall-backs.

    geo = estimate_pair(image_a, image_b, K_a, K_b, T_net, depth_a, depth_b, mode="auto")
    geo.T_1_from_2      # metric pose camera b -> camera a used downstream
    geo.pose_source     # "matches" | "matches_rotation" | "network"

`mode`: "network" skips matching and keeps the network's pose; "matches" takes the essential-matrix pose
whenever one was found; "auto" (default) also applies the degeneracy rules of `twoview.pose`.  Whatever the
mode, a pair on which matching fails keeps the network's pose unchanged.  The length of the translation is
the metric scale of `twoview.scale` (the network's depth at the triangulated inliers); when no scale can be
computed, the network's translation length is kept with the matched direction. A rotation-only pair keeps the
network's translation, shortened to the parallax the photos show (`twoview.scale.parallax_length`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from plana3r_core.twoview.match import Matches, match_images
from plana3r_core.twoview.pose import (
    SOURCE_MATCHES,
    SOURCE_NETWORK,
    SOURCE_ROTATION,
    RelativePose,
    bearings,
    estimate_pose,
)
from plana3r_core.twoview.scale import DepthMap, Scale, metric_scale, parallax_length, triangulate_inliers

POSE_MODES = ("auto", "network", "matches")


@dataclass
class PairGeometry:
    """What the two-view stage decided for one pair (a, b)."""

    T_1_from_2: np.ndarray  # [4, 4] camera b -> camera a, metres
    pose_source: str  # SOURCE_MATCHES, SOURCE_ROTATION or SOURCE_NETWORK
    reason: str
    matches: int = 0
    inliers: int = 0
    keypoints: tuple[int, int] = (0, 0)
    parallax_deg: float | None = None
    h_ratio: float | None = None
    scale: float | None = None  # metres per unit baseline (= translation length when pose_source is matches)
    scale_confidence: float | None = None
    scale_points: int = 0
    points_1: np.ndarray | None = None  # [M, 3] metric triangulated inliers in camera a
    pixels_1: np.ndarray | None = None  # [M, 2] their pixels in image a (uploaded)
    pixels_2: np.ndarray | None = None  # [M, 2] their pixels in image b (uploaded)
    timings_ms: dict[str, float] = field(default_factory=dict)

    def summary(self) -> dict:
        """JSON-friendly fields for result.json (see result_schema.PairGeometrySummary)."""
        return {
            "pose_source": self.pose_source,
            "pose_reason": self.reason,
            "keypoints": list(self.keypoints),
            "matches": self.matches,
            "inliers": self.inliers,
            "parallax_deg": self.parallax_deg,
            "homography_ratio": self.h_ratio,
            "scale_m": self.scale,
            "scale_confidence": self.scale_confidence,
            "scale_points": self.scale_points,
        }

    def inlier_matches(self) -> dict[str, np.ndarray] | None:
        """The triangulated inlier matches (pixels in both uploaded images, points in camera a), or None
        when the pose did not come from the matches.  Kept per view for the exports that need
        correspondences (`ViewResult.extras["twoview_matches"]`, read by export/colmap.py)."""
        if self.pixels_1 is None or self.pixels_2 is None or self.points_1 is None:
            return None
        return {"pixels_1": self.pixels_1, "pixels_2": self.pixels_2, "points_1": self.points_1}


def _pose(R_2_from_1: np.ndarray, t_2_from_1: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R_2_from_1.T
    T[:3, 3] = -R_2_from_1.T @ t_2_from_1
    return T


def _compose(
    rel: RelativePose, sc: Scale | None, T_net: np.ndarray, length_factor: float | None = None
) -> tuple[np.ndarray, str]:
    """The metric T_1_from_2 for a pose estimate (and a note on where its length came from)."""
    if rel.source == SOURCE_NETWORK:
        return T_net.copy(), ""
    if rel.source == SOURCE_ROTATION:
        T = T_net.copy()
        T[:3, :3] = rel.R.T
        if length_factor is None or length_factor >= 1.0:
            return T, ""
        T[:3, 3] *= length_factor
        return T, f"; the network's translation cut to {length_factor:.2f} of its length by the parallax"
    if sc is not None and sc.value is not None:
        return _pose(rel.R, rel.t * sc.value), ""
    length = float(np.linalg.norm(T_net[:3, 3]))
    return _pose(rel.R, rel.t * length), "; no metric scale: the network's translation length is kept"


def estimate_pair(
    image1: np.ndarray,
    image2: np.ndarray,
    K1: np.ndarray,
    K2: np.ndarray,
    T_net: np.ndarray,
    depth1: DepthMap | None,
    depth2: DepthMap | None,
    mode: str = "auto",
    matches: Matches | None = None,
) -> PairGeometry:
    """Pose of camera 2 relative to camera 1 from the photos, metric through the network's depth.

    K1, K2 in uploaded pixels; T_net the network's T_1_from_2; depth1, depth2 the network's depth in each
    view (for the scale; None skips it); matches: the pair's matches when already computed (focal step)."""
    if mode not in POSE_MODES:
        raise ValueError(f"pose mode must be one of {POSE_MODES}, got {mode!r}")
    T_net = np.asarray(T_net, np.float64)
    if mode == "network":
        return PairGeometry(T_net.copy(), SOURCE_NETWORK, "pose=network requested")
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    m = matches if matches is not None else match_images(image1, image2)
    timings["match"] = (time.perf_counter() - t0) * 1e3
    t0 = time.perf_counter()
    rel = estimate_pose(m, K1, K2, mode)
    timings["pose"] = (time.perf_counter() - t0) * 1e3
    t0 = time.perf_counter()
    sc, tri = None, None
    if rel.source == SOURCE_MATCHES:
        tri = triangulate_inliers(rel.R, rel.t, bearings(m.p1, K1), bearings(m.p2, K2), rel.inliers)
        if depth1 is not None and depth2 is not None:
            sc = metric_scale(tri, m.p1, m.p2, depth1, depth2)
    factor = None
    if rel.source == SOURCE_ROTATION and depth1 is not None:
        inl = rel.inliers
        x1, x2 = bearings(m.p1[inl], K1), bearings(m.p2[inl], K2)
        factor = parallax_length(rel.R, x1, x2, depth1.sample(m.p1[inl]), T_net[:3, 3])
    T, note = _compose(rel, sc, T_net, factor)
    timings["scale"] = (time.perf_counter() - t0) * 1e3
    geo = PairGeometry(
        T, rel.source, rel.reason + note, len(m), rel.num_inliers, m.keypoints, rel.parallax_deg,
        rel.h_ratio, timings_ms=timings,
    )  # fmt: skip
    if sc is not None:
        geo.scale, geo.scale_confidence, geo.scale_points = sc.value, sc.confidence, sc.points
    if tri is not None and len(tri.index):
        length = float(np.linalg.norm(T[:3, 3]))
        geo.points_1 = tri.X1 * length
        geo.pixels_1, geo.pixels_2 = m.p1[tri.index], m.p2[tri.index]
    return geo
