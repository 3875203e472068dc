"""The N-view step `_bundle` inside `pipeline.reconstruct`: adjusted poses, result.json fields, fall-back."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from plana3r_core.export.summary import build_summary
from plana3r_core.metrics.trajectory import trajectory_errors
from plana3r_core.model import build_model
from plana3r_core.options import ReconstructOptions
from plana3r_core.pipeline import reconstruct


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return build_model("tiny").eval()  # untrained: its depth (the metric scale) is arbitrary, its shape not


def test_four_views_adjusted_poses_and_result_fields(model, synthetic_views) -> None:
    v = synthetic_views
    opts = dict(refine=False)
    ba = reconstruct(v["images"], v["K"], model, ReconstructOptions(**opts))
    chain = reconstruct(v["images"], v["K"], model, ReconstructOptions(bundle=False, **opts))
    assert ba.bundle["status"] == "adjusted", ba.bundle
    assert chain.bundle["status"] == "chained" and "bundle=false" in chain.bundle["reason"]
    assert ba.timings_ms["bundle"] > 0 and "bundle" not in chain.timings_ms
    e_ba = trajectory_errors([w.T_1_from_k for w in ba.views], v["T_1_from"])
    e_ch = trajectory_errors([w.T_1_from_k for w in chain.views], v["T_1_from"])
    length = float(np.linalg.norm(v["T_1_from"][-1][:3, 3]))
    assert e_ba.ate_m < 0.02 * length, (e_ba, e_ch)  # the shape of the true trajectory (scale aside)
    assert e_ba.rotation_deg < 0.5
    assert e_ba.ate_m <= e_ch.ate_m + 0.005 * length
    assert ba.bundle["reprojection_error_px"] < ba.bundle["initial_reprojection_error_px"] + 1e-6
    # one scale for all views: the adjusted trajectory's steps keep the true ratios
    steps = np.linalg.norm(np.diff([w.T_1_from_k[:3, 3] for w in ba.views], axis=0), axis=1)
    assert steps.max() / steps.min() < 1.1
    # view k's primitives moved with its pose: rendered into camera k they look as in the chain
    for k in range(4):
        diff = np.abs(ba.views[k].depth - chain.views[k].depth)
        assert np.median(diff) < 1e-4 and np.mean(diff > 1e-2) < 0.02
    s = build_summary(ba)
    assert s.bundle is not None and s.bundle.status == "adjusted" and s.bundle.tracks >= 30
    for w in s.views:
        assert math.isfinite(w.reprojection_error_px) and 0 <= w.reprojection_error_px < 2.0
        assert w.track_count >= 15
    js = s.model_dump_json()
    assert '"reprojection_error_px"' in js and '"track_count"' in js
    c = build_summary(chain)
    assert c.bundle.status == "chained" and all(w.track_count is None for w in c.views)


def test_falls_back_to_the_chain_without_tracks(model, synthetic_views) -> None:
    v = synthetic_views
    images = [v["images"][0], v["images"][1], np.full_like(v["images"][0], 128)]  # the third pair: no matches
    r = reconstruct(images, v["K"][:3], model, ReconstructOptions(refine=False))
    assert r.bundle["status"] == "chained" and "(1, 2)" in r.bundle["reason"], r.bundle
    off = reconstruct(images, v["K"][:3], model, ReconstructOptions(refine=False, bundle=False))
    for a, b in zip(r.views, off.views, strict=True):
        np.testing.assert_array_equal(a.T_1_from_k, b.T_1_from_k)
    s = build_summary(r)
    assert s.bundle.status == "chained" and s.views[2].reprojection_error_px is None


def test_two_views_have_no_bundle(model, synthetic_pairs) -> None:
    p = synthetic_pairs[0]
    r = reconstruct(p["images"], p["K"], model, ReconstructOptions(refine=False))
    assert r.bundle is None and build_summary(r).bundle is None
