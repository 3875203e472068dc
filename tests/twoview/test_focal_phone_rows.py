"""plana3r eval --intrinsics phone,phone+matches: the measured alternative prior (a 26 mm-equivalent phone
camera, on the diagonal) replaces the true K, marked "prior" so that the focal step runs in the second."""

from __future__ import annotations

import math

import pytest

from plana3r_core.evaluation.evaluate import MODEL, PHONE_F35_MM, evaluate_set, phone_intrinsics
from plana3r_core.evaluation.pairs import resolve
from plana3r_core.model import build_model
from plana3r_core.options import ReconstructOptions


def test_phone_rows_use_26_mm_on_the_diagonal() -> None:
    (s,) = resolve("synthetic:1")
    p = next(iter(s))
    h, w = p.images[0].shape[:2]
    K = phone_intrinsics(p.images[0])
    assert K[0, 0] == K[1, 1] == pytest.approx(PHONE_F35_MM * math.hypot(w, h) / 43.27)
    assert K[0, 2] == pytest.approx((w - 1) / 2) and K[1, 2] == pytest.approx((h - 1) / 2)
    r = evaluate_set(build_model("tiny"), s, with_baselines=False, options=ReconstructOptions(refine=False),
                     intrinsics=["phone", "phone+matches"])  # fmt: skip
    plain, matched = (r["methods"][f"{MODEL} [K={k}]"] for k in ("phone", "phone+matches"))
    err = abs(K[0, 0] / p.K[0][0, 0] - 1)
    assert plain["focal"]["error_median"] == pytest.approx(err, rel=1e-3)
    assert plain["focal"]["from_matches"] == 0
    est = r["per_pair"][0][f"{MODEL} [K=phone+matches]"]["focal"]["estimate"]
    assert est is not None and est["prior_focal_px"] == pytest.approx(K[0, 0])  # the focal step ran
    if est["used"]:
        assert matched["focal"]["from_matches"] == 1
