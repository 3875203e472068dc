"""The ground-truth floor of a view, from its sensor depth (real sets have no floor annotation).

`gt_floor(depth, K)`: plane pseudo-labels of the depth (`data.planefit.fit_planes`, on every `STEP`-th pixel),
then the floor-like plane: normal within `twoview.floor.UPRIGHT_TOL_DEG` of the camera's up axis, at least
`MIN_PIXEL_FRACTION` of the pixels (the issue's check: 8 %), below the camera, the lowest of those. Returns
its camera-frame normal (facing the camera), the camera height (m) and its pixel mask at full resolution
(None: no floor).  Used by the camera-height prior (scripts/research/floor_prior.py, training split) and by
`plana3r eval --floor-prior` (is the floor the pipeline found the real one?).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from plana3r_core.data.planefit import fit_planes
from plana3r_core.twoview.floor import UP, UPRIGHT_TOL_DEG

STEP = 4
MIN_PIXEL_FRACTION = 0.08


@dataclass
class GtFloor:
    normal: np.ndarray  # [3] unit, camera frame, up
    height_m: float
    mask: np.ndarray  # [H, W] bool, full resolution
    fraction: float


def gt_floor(depth: np.ndarray | None, K: np.ndarray) -> GtFloor | None:
    if depth is None:
        return None
    d = np.asarray(depth, np.float64)
    H, W = d.shape
    sub = np.nan_to_num(d[::STEP, ::STEP], nan=0.0)
    Ks = np.asarray(K, np.float64).copy()
    Ks[:2] /= STEP  # pixel centres at integer coordinates: c' = c / STEP for a stride-STEP sampling
    fit = fit_planes(sub, Ks)
    best = None
    cos_tol = np.cos(np.radians(UPRIGHT_TOL_DEG))
    for i, (n, c) in enumerate(zip(fit.normals, fit.offsets, strict=True)):
        frac = float((fit.labels == i + 1).mean())
        h = -float(c)  # n·X = c, n facing the camera: c < 0 for a plane in front
        if n @ UP < cos_tol or frac < MIN_PIXEL_FRACTION or h <= 0:
            continue
        if best is None or h > best[1]:
            best = (i + 1, h, n, frac)
    if best is None:
        return None
    lab = np.repeat(np.repeat(fit.labels == best[0], STEP, 0), STEP, 1)[:H, :W]
    return GtFloor(np.asarray(best[2], np.float64), best[1], lab, best[3])
