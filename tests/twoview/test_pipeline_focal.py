"""The focal step of `pipeline.reconstruct`: views whose K is only the prior get the focal length from the
matches (intrinsics_source "matches"), the others keep theirs; the matches are computed once."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import plana3r_core.twoview.match as match_module
import plana3r_core.twoview.stage as stage_module
from plana3r_core.export.summary import build_summary
from plana3r_core.model import build_model
from plana3r_core.options import ReconstructOptions
from plana3r_core.pipeline import reconstruct


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return build_model("tiny").eval()


def _prior(image: np.ndarray) -> np.ndarray:
    h, w = image.shape[:2]
    return np.array([[1.2 * max(w, h), 0, (w - 1) / 2], [0, 1.2 * max(w, h), (h - 1) / 2], [0, 0, 1]])


def test_prior_views_get_the_focal_from_the_matches(model, synthetic_pairs, monkeypatch) -> None:
    p = synthetic_pairs[0]
    f_true = p["K"][0][0, 0]
    prior = [_prior(im) for im in p["images"]]
    assert abs(prior[0][0, 0] / f_true - 1) > 0.4  # 384 px against 247 px
    calls = []

    def counting(*args, **kwargs):
        calls.append(1)
        return match_module.match_images(*args, **kwargs)

    monkeypatch.setattr(stage_module, "match_images", counting)
    opts = ReconstructOptions(refine=False)
    r = reconstruct(p["images"], prior, model, opts, intrinsics_source=["prior", "prior"])
    assert not calls  # the focal step's matches are reused by the two-view stage
    assert r.timings_ms["focal"] > 0 and r.timings_ms["match"] > 0
    for v in r.views:
        assert v.extras["intrinsics_source"] == "matches", v.extras["focal_estimate"]["reason"]
        fe = v.extras["focal_estimate"]
        assert fe["used"] and fe["prior_focal_px"] == pytest.approx(prior[0][0, 0])
        assert v.K[0, 0] == v.K[1, 1] == pytest.approx(fe["focal_px"])
        assert abs(v.K[0, 0] / f_true - 1) < 0.1  # the prior is 55 % off
        np.testing.assert_allclose(v.K[:2, 2], prior[0][:2, 2])  # principal point unchanged
    s = build_summary(r)
    assert [v.intrinsics_source for v in s.views] == ["matches", "matches"]
    assert s.views[1].focal_estimate.used and s.views[1].focal_estimate.focal_px == pytest.approx(
        r.views[1].K[0, 0]
    )

    off = reconstruct(p["images"], prior, model, opts.model_copy(update={"focal_from_matches": False}),
                      intrinsics_source=["prior", "prior"])  # fmt: skip
    assert [v.extras["intrinsics_source"] for v in off.views] == ["prior", "prior"]
    assert "focal_estimate" not in off.views[0].extras and "focal" not in off.timings_ms
    np.testing.assert_array_equal(off.views[0].K, prior[0])
    assert len(calls) == 1  # without the focal step, the two-view stage matches itself


def test_given_intrinsics_are_never_changed(model, synthetic_pairs) -> None:
    p = synthetic_pairs[0]
    prior = [_prior(im) for im in p["images"]]
    r = reconstruct(p["images"], prior, model, ReconstructOptions(refine=False))  # None: all "given"
    assert [v.extras["intrinsics_source"] for v in r.views] == ["given", "given"]
    np.testing.assert_array_equal(r.views[1].K, prior[1])
    mixed = reconstruct(p["images"], prior, model, ReconstructOptions(refine=False),
                        intrinsics_source=["given", "prior"])  # fmt: skip
    assert [v.extras["intrinsics_source"] for v in mixed.views] == ["given", "prior"]
    assert "no adjacent view" in mixed.views[1].extras["focal_estimate"]["reason"]
    np.testing.assert_array_equal(mixed.views[1].K, prior[1])


def test_featureless_photos_keep_the_prior_and_say_why(model) -> None:
    images = [np.full((120, 160, 3), 90, np.uint8), np.full((120, 160, 3), 200, np.uint8)]
    prior = [_prior(im) for im in images]
    r = reconstruct(images, prior, model, ReconstructOptions(refine=False), intrinsics_source=["prior"] * 2)
    for v in r.views:
        assert v.extras["intrinsics_source"] == "prior"
        assert v.extras["focal_estimate"]["used"] is False
        assert v.extras["focal_estimate"]["reason"].startswith("too few matches")
        np.testing.assert_array_equal(v.K, prior[0])
    assert build_summary(r).views[0].focal_estimate.reason.startswith("too few matches")


@pytest.mark.parametrize(
    ("sources", "message"),
    [
        (["prior"], "1 intrinsics_source values for 2 images"),
        (["prior", "guess"], "intrinsics_source\\[1\\]"),
    ],
)
def test_bad_intrinsics_source(model, sources, message) -> None:
    images = [np.zeros((64, 64, 3), np.uint8)] * 2
    with pytest.raises(ValueError, match=message):
        reconstruct(images, _prior(images[0]), model, intrinsics_source=sources)
