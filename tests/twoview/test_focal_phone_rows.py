"""plana3r eval --intrinsics phone,phone+matches: the measured alternative prior (a 26 mm-equivalent phone
camera, on the diagonal) replaces the true K, marked "prior" so that the focal step runs in the second."""

from __future__ import annotations

import math

import pytest

from plana3r_core.evaluation.evaluate import MODEL, evaluate_set, phone_intrinsics
from plana3r_core.evaluation.pairs import resolve
from plana3r_core.model import build_model
from plana3r_core.options import ReconstructOptions


def test_phone_rows_use_26_mm_on_the_diagonal() -> None:
    """The phone prior is 26 mm on the diagonal (the literal, not the module's constant); on a pair with 204
    essential inliers (held-out seed 5) the focal step uses its estimate, within 5 % of the true focal
    length (measured 2.2 %; the 26 mm prior happens to be 1.8 % off on this synthetic camera)."""
    (s,) = resolve("synthetic:1")
    s.seeds = [s.seeds[0] + 5]  # 204 inliers at the phone prior (seeds 0-3 have < 40 matches)
    p = next(iter(s))
    h, w = p.images[0].shape[:2]
    K = phone_intrinsics(p.images[0])
    assert K[0, 0] == K[1, 1] == pytest.approx(26.0 * math.hypot(w, h) / 43.27)
    assert K[0, 2] == pytest.approx((w - 1) / 2) and K[1, 2] == pytest.approx((h - 1) / 2)
    r = evaluate_set(build_model("tiny"), s, with_baselines=False, options=ReconstructOptions(refine=False),
                     intrinsics=["phone", "phone+matches"])  # fmt: skip
    plain, matched = (r["methods"][f"{MODEL} [K={k}]"] for k in ("phone", "phone+matches"))
    err = abs(K[0, 0] / p.K[0][0, 0] - 1)
    assert plain["focal"]["error_median"] == pytest.approx(err, rel=1e-3)
    assert plain["focal"]["from_matches"] == 0
    est = r["per_pair"][0][f"{MODEL} [K=phone+matches]"]["focal"]["estimate"]
    assert est is not None and est["prior_focal_px"] == pytest.approx(K[0, 0])  # the focal step ran
    assert est["used"] and est["inliers"] >= 40
    assert matched["focal"]["from_matches"] == 1
    assert abs(est["focal_px"] / p.K[0][0, 0] - 1) < 0.05  # the true focal length (measured 2.2 %)
    assert matched["focal"]["error_median"] == pytest.approx(
        abs(est["focal_px"] / p.K[0][0, 0] - 1), rel=1e-3
    )
