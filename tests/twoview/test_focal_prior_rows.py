"""plana3r eval --intrinsics prior,colmap,colmap+matches: the prior rows withhold the true K and take the
product's prior (a 26 mm-equivalent phone camera on the diagonal); the colmap rows take COLMAP's 1.2 x the
long side instead (the prior until Run 11), marked "prior" so that the focal step runs in colmap+matches."""

from __future__ import annotations

import math

import pytest

from plana3r_core.evaluation.evaluate import MODEL, colmap_intrinsics, evaluate_set
from plana3r_core.evaluation.pairs import resolve
from plana3r_core.inputs.photo import prior_intrinsics
from plana3r_core.model import build_model
from plana3r_core.options import ReconstructOptions


def test_prior_is_26_mm_on_the_diagonal() -> None:
    K = prior_intrinsics(640, 480).matrix()
    assert K[0, 0] == K[1, 1] == pytest.approx(26.0 * 800.0 / 43.27)  # 480.7 px: about 67 deg wide
    assert math.degrees(2 * math.atan(320 / K[0, 0])) == pytest.approx(67.3, abs=0.1)
    assert K[0, 2] == pytest.approx(319.5) and K[1, 2] == pytest.approx(239.5)
    portrait = prior_intrinsics(480, 640).matrix()  # the diagonal: the same focal length either way up
    assert portrait[0, 0] == pytest.approx(K[0, 0])


def test_prior_and_colmap_rows() -> None:
    """The rows' K against the literal 26 mm / 1.2 x long side; on a pair with enough essential inliers
    (held-out seed 5: seeds 0-3 have < 40 matches) the focal step uses its estimate, near the true f."""
    (s,) = resolve("synthetic:1")
    s.seeds = [s.seeds[0] + 5]
    p = next(iter(s))
    h, w = p.images[0].shape[:2]
    K = colmap_intrinsics(p.images[0])
    assert K[0, 0] == K[1, 1] == pytest.approx(1.2 * max(w, h))
    assert K[0, 2] == pytest.approx((w - 1) / 2) and K[1, 2] == pytest.approx((h - 1) / 2)
    r = evaluate_set(build_model("tiny"), s, with_baselines=False, options=ReconstructOptions(refine=False),
                     intrinsics=["prior", "colmap", "colmap+matches"])  # fmt: skip
    prior, plain, matched = (r["methods"][f"{MODEL} [K={k}]"] for k in ("prior", "colmap", "colmap+matches"))
    f_true = p.K[0][0, 0]
    assert prior["focal"]["error_median"] == pytest.approx(abs(26.0 * math.hypot(w, h) / 43.27 / f_true - 1),
                                                           rel=1e-3)  # fmt: skip
    assert plain["focal"]["error_median"] == pytest.approx(abs(K[0, 0] / f_true - 1), rel=1e-3)
    assert prior["focal"]["from_matches"] == plain["focal"]["from_matches"] == 0
    est = r["per_pair"][0][f"{MODEL} [K=colmap+matches]"]["focal"]["estimate"]
    assert est is not None and est["prior_focal_px"] == pytest.approx(K[0, 0])  # the focal step ran
    assert est["used"] and est["inliers"] >= 40
    assert matched["focal"]["from_matches"] == 1
    assert abs(est["focal_px"] / f_true - 1) < 0.05  # the true focal length
