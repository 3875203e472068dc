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
    low: float = -np.inf  # log network depth range of the points (clamp: the factor is constant outside)
    high: float = np.inf

    def log_factor(self, d: np.ndarray, clamp: bool = False) -> np.ndarray:
        x = np.log(np.maximum(d, 1e-9))
        xc = np.clip(x, self.low, self.high) if clamp else x
        return self.offset + self.slope * (xc - self.centre) - xc

    def summary(self) -> dict:
        return {"slope": self.slope, "factor_at_points": float(np.exp(self.offset - self.centre)),
                "points": self.points, "spread": self.spread, "log_span": self.log_span}  # fmt: skip


def not_applied(reason: str) -> dict:
    """The summary of a view left as it is (result.json views[k].depth_shape)."""
    return {"applied": False, "reason": reason}


def fit_remap(d: np.ndarray, z: np.ndarray, slope: bool = True) -> Remap | None:
    """The remap from network depths d and triangulated depths z of the same points (None: < MIN_POINTS
    usable).  slope=False: one factor (slope 1), the Cauchy-weighted mean of log(z / d)."""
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
        if not slope:
            a = float(np.sum(w * (y - (x - x0))) / np.sum(w))
            continue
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


def primitive_factors(
    centre_depth: np.ndarray,
    remap: Remap,
    point_prim: np.ndarray,
    point_log_ratio: np.ndarray,
    local: bool,
    clamp: bool = True,
    keep_others: bool = False,
) -> np.ndarray:
    """Factor per primitive (its centre's depth [P]): the remap's at that depth (clamp: within the points'
    depth range), blended with the median log ratio of the points drawn on it (point_prim [M]: primitive
    index per point, -1 none).  keep_others: factor 1 for the primitives without points (a probe variant)."""
    lf = np.zeros(len(centre_depth)) if keep_others else remap.log_factor(centre_depth, clamp)
    if local:
        for j in np.unique(point_prim[point_prim >= 0]):
            own = point_log_ratio[point_prim == j]
            w = len(own) / (len(own) + LOCAL_POINTS)
            lf[j] = (1 - w) * lf[j] + w * float(np.median(own))
    return np.exp(lf)


def scale_about_camera(prims: Primitives, factors: torch.Tensor) -> Primitives:
    """Primitives in their camera's frame, each scaled about the camera centre by its factor [P]."""
    f = factors.to(prims.centers)
    return replace(prims, centers=prims.centers * f[:, None], radii=prims.radii * f[:, None])


def correct_view(
    prims: Primitives,
    K: torch.Tensor,
    size: tuple[int, int],
    px: np.ndarray,
    z: np.ndarray,
    *,
    slope: bool = True,
    local: bool = True,
    clamp: bool = True,
    keep_others: bool = False,
    backend: str | None = None,
) -> tuple[Primitives, dict]:
    """One view's primitives (its camera's frame) corrected by points at network pixels px [M, 2] with
    triangulated depth z [M] (same camera).  Returns (primitives, summary: result.json views[k].depth_shape);
    unchanged with a reason when the points are too few.  The defaults are the product's method; slope=False
    (one factor), local=False, clamp=False and keep_others=True are the variants that
    scripts/research/depth_shape_probe.py compares."""
    from plana3r_core.render import render_primitives

    h, w = size
    r = render_primitives(prims.centers, prims.quats, prims.radii, K.to(prims.centers),
                          torch.eye(4).to(prims.centers), h, w, backend=backend)  # fmt: skip
    alpha = r.alpha.double().cpu().numpy()
    depth = np.where(alpha > MIN_ALPHA, r.depth.double().cpu().numpy() / np.maximum(alpha, 1e-6), 0.0)
    prim_id = r.prim_id.cpu().numpy()
    u = np.rint(px[:, 0]).astype(np.int64)
    v = np.rint(px[:, 1]).astype(np.int64)
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    d = np.zeros(len(px))
    pid = np.full(len(px), -1, np.int64)
    d[inside] = depth[v[inside], u[inside]]
    pid[inside] = prim_id[v[inside], u[inside]]
    ok = (d > 0) & (z > 0) & np.isfinite(z)
    remap = fit_remap(d[ok], z[ok], slope=slope)
    if remap is None:
        return prims, not_applied(f"fewer than {MIN_POINTS} matched points with a depth")
    zc = prims.centers[:, 2].double().cpu().numpy()
    f = primitive_factors(np.maximum(zc, 1e-6), remap, pid[ok], np.log(z[ok] / d[ok]), local, clamp,
                          keep_others)  # fmt: skip
    out = scale_about_camera(prims, torch.from_numpy(f))
    on = int(np.count_nonzero(np.bincount(pid[ok][pid[ok] >= 0], minlength=len(f)))) if local else 0
    return out, {"applied": True, "reason": None, **remap.summary(), "primitives_with_points": on,
                 "factor_min": float(f.min()), "factor_max": float(f.max())}  # fmt: skip
