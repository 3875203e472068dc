"""Plane pseudo-labels fitted to depth, checked on synthetic rooms where the true planes are known."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from plana3r_core.data.cameras import CameraConfig
from plana3r_core.data.planefit import DIST_ABS, DIST_REL, fit_planes
from plana3r_core.data.synthetic import SyntheticConfig, generate_pair

CFG = SyntheticConfig(camera=dataclasses.replace(CameraConfig(), width=128, height=96))


def _scores(fit, gt_ids: np.ndarray, gt_normals: np.ndarray) -> tuple[float, float, float]:
    """(purity: share of labelled pixels on their label's majority true plane; coverage: share of the pixels
    of true planes covering ≥ 5 % of the image that got a label; median normal error in degrees)."""
    lab = fit.labels
    m = lab > 0
    majority = sum(np.bincount(gt_ids[lab == k]).max() for k in range(1, lab.max() + 1) if (lab == k).any())
    ids, counts = np.unique(gt_ids, return_counts=True)
    big = ids[(counts >= 0.05 * gt_ids.size) & (ids > 0)]
    cos = (fit.normal_map() * gt_normals).sum(0)[m]
    err = np.degrees(np.arccos(np.clip(cos, -1, 1)))
    return majority / max(int(m.sum()), 1), float(m[np.isin(gt_ids, big)].mean()), float(np.median(err))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_planes_of_exact_depth_match_the_true_planes(seed: int) -> None:
    p = generate_pair(seed, CFG)
    fit = fit_planes(p["depth"][0].numpy(), p["K"][0].numpy())
    purity, coverage, nerr = _scores(fit, p["plane_id"][0].numpy(), p["normal"][0].numpy())
    assert len(fit.offsets) >= 3
    assert purity >= 0.97 and coverage >= 0.85 and nerr < 1.0
    # every fitted plane equation holds on its pixels (within the documented distance tolerance)
    d = p["depth"][0].numpy()
    K = p["K"][0].numpy()
    v, u = np.mgrid[0:96, 0:128]
    X = np.stack([(u - K[0, 2]) / K[0, 0] * d, (v - K[1, 2]) / K[1, 1] * d, d], -1)
    for k, (n, c) in enumerate(zip(fit.normals, fit.offsets, strict=True), start=1):
        sel = fit.labels == k
        z = np.median(d[sel])
        assert np.median(np.abs(X[sel] @ n - c)) < DIST_ABS + DIST_REL * z**2


def test_planes_of_noisy_depth_stay_pure() -> None:
    """Sensor-like noise (σ = 0.002·z² m): fewer pixels labelled, but labels stay on one true plane."""
    for seed in (0, 1):
        p = generate_pair(seed, CFG)
        d = p["depth"][0].numpy().astype(np.float64)
        noisy = d + 0.002 * d**2 * np.random.default_rng(seed).standard_normal(d.shape)
        fit = fit_planes(noisy, p["K"][0].numpy())
        purity, coverage, nerr = _scores(fit, p["plane_id"][0].numpy(), p["normal"][0].numpy())
        assert purity >= 0.95 and coverage >= 0.5 and nerr < 3.0


def test_no_planes_in_invalid_or_rough_depth() -> None:
    K = np.array([[100.0, 0, 63.5], [0, 100.0, 47.5], [0, 0, 1]])
    assert fit_planes(np.zeros((96, 128)), K).labels.max() == 0
    rough = 2.0 + np.random.default_rng(0).uniform(0, 1.0, (96, 128))  # no plane anywhere
    assert (fit_planes(rough, K).labels > 0).mean() < 0.05
