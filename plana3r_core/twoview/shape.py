"""Depth shape from the matches: the network's depth of a view corrected by the pair's triangulated inliers.

Once a pair's pose and scale are set (pipeline step `_shape`, after `_scale`, before `_refine`), its
triangulated inlier matches have the photos' depth ratios (metric with a scale hint, at the network's scale
without one).  The network's depth range is compressed and its shape often wrong (docs/quality.md, "Run 10,
2026-12-22"), which one global factor cannot undo.  Per view, from the points with a rendered depth d (the
view's own primitives in its own camera, network pixels) and a triangulated depth z:

* a monotone remap in log depth, log z = a + b (log d - x0) (x0: the points' median log d), fitted by
  iteratively reweighted least squares (Cauchy weights on the log residuals) with a Gaussian prior
  b ~ N(1, `SLOPE_PRIOR_SD`^2) against the residuals' robust spread (at least `NOISE_FLOOR`): where the points
  span no depth range the slope stays ~1 and the remap is one factor; b is bounded to
  [1 / `MAX_SLOPE`, `MAX_SLOPE`].  The remap is determined only over the points' depths: outside their 5-95 %
  range of log d the factor is the one at the nearer end (no extrapolation of the slope);
* per primitive, with the points drawn on it (the render's primitive id at the point's pixel): the median
  log ratio log(z / d) of its own points, blended with the remap's log factor at its depth with the weight
  n / (n + `LOCAL_POINTS`).

Every primitive of the view is then scaled about the camera centre by its factor: its centre moves along its
viewing ray, its half-extents scale with it (it covers the same pixels), its orientation is kept.  The depth
maps, planes and GLB drawn later follow.  Fewer than `MIN_POINTS` points: the view is left as it is.  The
correction is scale-equivariant (scaling d and z by one factor scales the result by it).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import torch

from plana3r_core.primitives import Primitives
from plana3r_core.twoview.scale import sample_nearest

MIN_POINTS = 8  # points with both depths needed to correct a view
SLOPE_PRIOR_SD = 0.5  # prior standard deviation of the log-log slope around 1
MAX_SLOPE = 2.0  # the slope is kept in [1 / MAX_SLOPE, MAX_SLOPE]
NOISE_FLOOR = 0.05  # lower bound of the log-residual spread used against the prior
LOCAL_POINTS = 3.0  # a primitive's own points weigh n / (n + LOCAL_POINTS) against the remap
IRLS_STEPS = 10
MIN_ALPHA = 0.5  # pixels with less rendered coverage give no depth


@dataclass
class Remap:
    """log z = offset + slope (log d - centre): the photos' depth z from the network's depth d."""

    offset: float
    slope: float
    centre: float
    points: int
    spread: float  # robust spread (normalised MAD) of the log residuals
    log_span: float  # standard deviation of the points' log network depth
    low: float = -np.inf  # log network depth range of the points: the factor is constant outside it
    high: float = np.inf

    def log_factor(self, d: np.ndarray) -> np.ndarray:
        x = np.clip(np.log(np.maximum(d, 1e-9)), self.low, self.high)
        return self.offset + self.slope * (x - self.centre) - x

    def summary(self) -> dict:
        return {"slope": self.slope, "factor_at_points": float(np.exp(self.offset - self.centre)),
                "points": self.points, "spread": self.spread, "log_span": self.log_span}  # fmt: skip


def not_applied(reason: str) -> dict:
    """The summary of a view left as it is (result.json views[k].depth_shape)."""
    return {"applied": False, "reason": reason}


def fit_remap(d: np.ndarray, z: np.ndarray) -> Remap | None:
    """The remap from network depths d and triangulated depths z of the same points (None: < MIN_POINTS
    usable)."""
    ok = np.isfinite(d) & np.isfinite(z) & (d > 0) & (z > 0)
    if int(ok.sum()) < MIN_POINTS:
        return None
    x, y = np.log(d[ok]), np.log(z[ok])
    x0 = float(np.median(x))
    span = float(np.std(x))
    r = y - x
    a, b = float(np.median(r)) + x0, 1.0
    w = np.ones_like(x)
    for _ in range(IRLS_STEPS):
        res = y - (a + b * (x - x0))
        s = max(float(1.4826 * np.median(np.abs(res - np.median(res)))), NOISE_FLOOR)
        w = 1.0 / (1.0 + (res / (2.385 * s)) ** 2)  # Cauchy weights
        xm = float(np.sum(w * x) / np.sum(w))
        ym = float(np.sum(w * y) / np.sum(w))
        sxx = float(np.sum(w * (x - xm) ** 2)) / s**2
        sxy = float(np.sum(w * (x - xm) * (y - ym))) / s**2
        prior = 1.0 / SLOPE_PRIOR_SD**2
        b = float(np.clip((sxy + prior) / (sxx + prior), 1.0 / MAX_SLOPE, MAX_SLOPE))
        a = ym - b * (xm - x0)
    res = y - (a + b * (x - x0))
    s = float(1.4826 * np.median(np.abs(res - np.median(res))))
    lo, hi = np.percentile(x, [5, 95])
    return Remap(a, b, x0, int(ok.sum()), s, span, float(lo), float(hi))


def blend_points(log_factor: np.ndarray, point_prim: np.ndarray, point_log_ratio: np.ndarray) -> np.ndarray:
    """Per primitive, its log factor [P] blended with the median log ratio log(z / d) of the points drawn on
    it (point_prim [M]: primitive index per point, -1 none) with the weight n / (n + LOCAL_POINTS)."""
    lf = np.array(log_factor, np.float64)
    for j in np.unique(point_prim[point_prim >= 0]):
        own = point_log_ratio[point_prim == j]
        w = len(own) / (len(own) + LOCAL_POINTS)
        lf[j] = (1 - w) * lf[j] + w * float(np.median(own))
    return lf


def scale_about_camera(prims: Primitives, factors: torch.Tensor) -> Primitives:
    """Primitives in their camera's frame, each scaled about the camera centre by its factor [P]."""
    f = factors.to(prims.centers)
    return replace(prims, centers=prims.centers * f[:, None], radii=prims.radii * f[:, None])


def depth_at_points(
    prims: Primitives, K: torch.Tensor, size: tuple[int, int], px: np.ndarray, backend: str | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """The view's own rendered depth (render.alpha_normalised_depth, 0: none) and primitive id (-1: none)
    at network pixels px [M, 2] (nearest pixel; primitives in their camera's frame, network size (h, w))."""
    from plana3r_core.render import alpha_normalised_depth, render_primitives

    h, w = size
    r = render_primitives(prims.centers, prims.quats, prims.radii, K.to(prims.centers),
                          torch.eye(4).to(prims.centers), h, w, backend=backend)  # fmt: skip
    depth = alpha_normalised_depth(r, MIN_ALPHA).double().cpu().numpy()
    return sample_nearest(depth, px), sample_nearest(r.prim_id.cpu().numpy(), px, fill=-1)


def corrected(prims: Primitives, factors: np.ndarray, remap: Remap, point_prim: np.ndarray | None):
    """(primitives scaled by their factors [P], summary: result.json views[k].depth_shape); point_prim: the
    primitive of each point used per primitive (None: none used)."""
    on = 0 if point_prim is None else int(np.unique(point_prim[point_prim >= 0]).size)
    out = scale_about_camera(prims, torch.from_numpy(factors))
    return out, {"applied": True, "reason": None, **remap.summary(), "primitives_with_points": on,
                 "factor_min": float(factors.min()), "factor_max": float(factors.max())}  # fmt: skip


def correct_view(
    prims: Primitives,
    K: torch.Tensor,
    size: tuple[int, int],
    px: np.ndarray,
    z: np.ndarray,
    *,
    backend: str | None = None,
) -> tuple[Primitives, dict]:
    """One view's primitives (its camera's frame) corrected by points at network pixels px [M, 2] with
    triangulated depth z [M] (same camera): the remap at each primitive's centre depth, blended with its own
    points.  Returns (primitives, summary: result.json views[k].depth_shape); unchanged with a reason when
    the points are too few.  Variants (one factor, no blend, no clamp) are compared by
    scripts/research/depth_shape_probe.py."""
    d, pid = depth_at_points(prims, K, size, px, backend)
    ok = (d > 0) & (z > 0) & np.isfinite(z)
    remap = fit_remap(d[ok], z[ok])
    if remap is None:
        return prims, not_applied(f"fewer than {MIN_POINTS} matched points with a depth")
    zc = np.maximum(prims.centers[:, 2].double().cpu().numpy(), 1e-6)
    lf = blend_points(remap.log_factor(zc), pid[ok], np.log(z[ok] / d[ok]))
    return corrected(prims, np.exp(lf), remap, pid[ok])
