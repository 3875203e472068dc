"""Every K the API accepts runs (issue 14.3): a property test from the API's intrinsics parser through the
real `pipeline.reconstruct` (tiny model, compiled renderer), for focal lengths anywhere in the accepted
range (0.05-50 x the image width, including its ends) and principal points anywhere in the image."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from plana3r_core.inputs.intrinsics import FOCAL_RANGE
from service.problems import ProblemError
from service.uploads import ImageIn, parse_intrinsics

SIZES = [(64, 48), (48, 64), (96, 40), (40, 96), (128, 96)]


@pytest.fixture(scope="module")
def tiny():
    from plana3r_core.model import load_model

    return load_model("tiny", None, "cpu")


def _image(w: int, h: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.kron(
        (rng.random((h // 8 + 1, w // 8 + 1, 3)) * 255).astype(np.uint8), np.ones((8, 8, 1), np.uint8)
    )[:h, :w].copy()


focal = st.one_of(
    st.floats(FOCAL_RANGE[0], FOCAL_RANGE[1]),  # inside the range, as a multiple of the width
    st.sampled_from(FOCAL_RANGE),  # its ends
    st.floats(1e-300, 1e300),  # anything: only what the API accepts goes on
)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    size=st.sampled_from(SIZES),
    fx=focal,
    fy=focal,
    u=st.floats(0.0, 1.0),
    v=st.floats(0.0, 1.0),
    absolute=st.booleans(),
)
def test_every_accepted_k_reconstructs(tiny, size, fx, fy, u, v, absolute):
    from plana3r_core.pipeline import reconstruct

    w, h = size
    if not absolute:  # relative draws: scale by the width
        fx, fy = fx * w, fy * w
    k = {"fx": fx, "fy": fy, "cx": -0.5 + u * w, "cy": -0.5 + v * h}
    images = [ImageIn(b"", "png", w, h), ImageIn(b"", "png", w, h)]
    try:
        accepted = parse_intrinsics(json.dumps(k), images)
    except ProblemError as exc:
        assert exc.kind.slug == "invalid-intrinsics"
        assume(False)
    Ks = [np.array([[d["fx"], 0, d["cx"]], [0, d["fy"], d["cy"]], [0, 0, 1.0]]) for d in accepted]
    recon = reconstruct([_image(w, h, 0), _image(w, h, 1)], Ks, tiny)
    assert len(recon.views) == 2
    for view in recon.views:
        assert view.depth.shape == (h, w)
        assert np.isfinite(view.T_1_from_k).all()
        d = view.depth
        assert not np.isnan(d).all() and ((d > 0) & np.isfinite(d)).any()  # some real depth, not all NaN/0
        assert (np.isfinite(d) | (view.alpha <= 0)).all()  # non-finite depth only where nothing was drawn
