"""Depth metrics (Eigen et al. conventions), on metric z-depth maps.

Valid pixels: the ground truth is finite and inside (min_depth, max_depth] (defaults 1e-3 m and 10 m, the
NYU / ScanNet indoor convention) *and* the prediction is finite and > 0.  Metrics are averaged over those
pixels; `coverage` is the fraction of valid-GT pixels that also have a prediction, so holes in a planar
prediction are reported rather than silently penalised or hidden.  Predictions are clipped to
[min_depth, max_depth] before the errors are taken.  No median scaling by default (the model is metric);
`median_scale=True` rescales the prediction by median(gt)/median(pred) over the valid pixels first.

    AbsRel = mean |p - g| / g          SqRel = mean (p - g)² / g
    RMSE   = sqrt(mean (p - g)²)       RMSE_log = sqrt(mean (ln p - ln g)²)
    log10  = mean |log10 p - log10 g|  δ_k = mean[max(p/g, g/p) < 1.25^k], k = 1, 2, 3
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


@dataclass
class DepthMetrics:
    abs_rel: float
    sq_rel: float
    rmse: float
    rmse_log: float
    log10: float
    delta1: float
    delta2: float
    delta3: float
    coverage: float  # valid pixels / pixels with valid ground truth
    n_valid: int

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def depth_metrics(
    pred: np.ndarray, gt: np.ndarray, *, min_depth: float = 1e-3, max_depth: float = 10.0,
    median_scale: bool = False,
) -> DepthMetrics:  # fmt: skip
    pred = np.asarray(pred, np.float64)
    gt = np.asarray(gt, np.float64)
    if pred.shape != gt.shape:
        raise ValueError(f"pred {pred.shape} and gt {gt.shape} differ in shape")
    if not 0 <= min_depth < max_depth:
        raise ValueError("need 0 <= min_depth < max_depth")
    gt_ok = np.isfinite(gt) & (gt > min_depth) & (gt <= max_depth)
    ok = gt_ok & np.isfinite(pred) & (pred > 0)
    n_gt = int(gt_ok.sum())
    n = int(ok.sum())
    if n == 0:
        nan = float("nan")
        return DepthMetrics(nan, nan, nan, nan, nan, nan, nan, nan, 0.0, 0)
    p, g = pred[ok], gt[ok]
    if median_scale:
        p = p * (np.median(g) / np.median(p))
    p = np.clip(p, min_depth, max_depth)
    diff = p - g
    ratio = np.maximum(p / g, g / p)
    return DepthMetrics(
        abs_rel=float(np.mean(np.abs(diff) / g)),
        sq_rel=float(np.mean(diff**2 / g)),
        rmse=float(np.sqrt(np.mean(diff**2))),
        rmse_log=float(np.sqrt(np.mean((np.log(p) - np.log(g)) ** 2))),
        log10=float(np.mean(np.abs(np.log10(p) - np.log10(g)))),
        delta1=float(np.mean(ratio < 1.25)),
        delta2=float(np.mean(ratio < 1.25**2)),
        delta3=float(np.mean(ratio < 1.25**3)),
        coverage=n / n_gt if n_gt else 0.0,
        n_valid=n,
    )
