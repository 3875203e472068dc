"""The floor cue (plana3r_core.twoview.floor), its fusion step in the pipeline and the floor merge."""

from __future__ import annotations

import contextlib
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from plana3r_core.twoview.floor import MAX_FACTOR, PRIOR, floor_from_points, fuse_scale


def _pitch(deg: float) -> np.ndarray:
    a = np.radians(deg)  # camera turned down by `deg` (OpenCV: y down, z forward)
    return np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])


def _rect(rng, n, x, y, z):
    """n points uniformly on an axis-aligned rectangle (one of x, y, z a constant)."""
    pick = [np.full(n, v) if np.isscalar(v) else rng.uniform(*v, n) for v in (x, y, z)]
    return np.stack(pick, 1)


def _view(P_world: np.ndarray, pitch_deg: float, rng, noise: float = 0.005) -> np.ndarray:
    X = P_world @ _pitch(pitch_deg).T
    X = X[(X[:, 2] > 0.3) & (np.abs(X[:, 0] / X[:, 2]) < 0.6) & (np.abs(X[:, 1] / X[:, 2]) < 0.45)]
    return X * (1 + noise * rng.standard_normal((len(X), 1)))


def _room(rng, height: float) -> np.ndarray:
    """A room in a level camera's frame (y down): floor `height` below, back and side walls, a table."""
    return np.concatenate([
        _rect(rng, 500, (-2.5, 2.5), height, (0.8, 6.0)),  # floor
        _rect(rng, 400, (-2.5, 2.5), (height - 2.6, height), 6.0),  # back wall
        _rect(rng, 200, -2.5, (height - 2.6, height), (0.8, 6.0)),  # left wall
        _rect(rng, 150, (-0.5, 0.5), height - 0.75, (2.0, 3.0)),  # table top
    ])  # fmt: skip


@pytest.mark.parametrize("pitch", [0.0, 20.0, 30.0])
def test_room_with_known_camera_height_recovers_the_scale(pitch: float) -> None:
    rng = np.random.default_rng(1)
    true_h = PRIOR.median_m  # the room's camera is held at the prior height
    net_scale = 0.7  # the network's scale is 30 % short: every length is 0.7 of the truth
    X = _view(_room(rng, true_h), pitch, rng) * net_scale
    cue = floor_from_points(X)
    assert cue is not None  # the table top has floor points below it: refused, the floor kept
    assert cue.tilt_deg() == pytest.approx(pitch, abs=2.0)
    assert cue.height_m / net_scale == pytest.approx(true_h, rel=0.02)  # the lowest: the floor, not the table
    fusion = fuse_scale(cue)
    assert fusion.floor_factor == pytest.approx(1 / net_scale, rel=0.02)  # the cue's own scale within 2 %
    # the weighted geometric mean moves the scale toward the floor's by the documented weight
    w = (
        cue.confidence
        / PRIOR.sigma_floor**2
        / (cue.confidence / PRIOR.sigma_floor**2 + PRIOR.sigma_network**-2)
    )
    assert fusion.weight == pytest.approx(w)
    assert np.log(fusion.factor) == pytest.approx(w * np.log(fusion.floor_factor))
    assert 1.0 < fusion.factor < fusion.floor_factor


def test_a_photo_pitched_beyond_the_upright_tolerance_has_no_floor() -> None:
    rng = np.random.default_rng(5)
    assert floor_from_points(_view(_room(rng, 1.4), 45.0, rng)) is None  # UPRIGHT_TOL_DEG = 35


def test_tabletop_close_up_is_not_taken_for_the_floor() -> None:
    rng = np.random.default_rng(2)
    # 0.5 m above a 1.6 x 1.2 m table top, looking down 30° (within the upright tolerance), a box standing on
    # it; no floor in view: the table is the lowest plane seen and passes the detector's tests ...
    top = _rect(rng, 800, (-0.8, 0.8), 0.5, (0.2, 1.4))
    box = _rect(rng, 150, (-0.2, 0.1), (0.3, 0.5), 0.8)  # a box's front face on the table
    X = _view(np.concatenate([top, box]), 30.0, rng)
    cue = floor_from_points(X)
    assert cue is not None and cue.height_m == pytest.approx(0.5, rel=0.05)
    fusion = fuse_scale(cue)  # ... but the camera height it implies (0.5 m against the prior) is refused
    assert fusion.floor_factor > MAX_FACTOR
    assert fusion.factor == 1.0 and fusion.weight == 0.0


def test_photo_with_no_floor_leaves_the_scale_unchanged() -> None:
    from plana3r_core.options import ReconstructOptions
    from plana3r_core.pipeline import _floor_scale
    from plana3r_core.primitives import Primitives
    from plana3r_core.twoview.stage import PairGeometry

    rng = np.random.default_rng(3)
    wall = _rect(rng, 500, (-2, 2), (-1.5, 1.0), 3.0)  # a wall facing the camera, a shelf's side
    side = _rect(rng, 200, 1.2, (-1.5, 1.0), (1.0, 3.0))
    X = _view(np.concatenate([wall, side]), 0.0, rng)
    assert floor_from_points(X) is None
    T = np.eye(4)
    T[:3, 3] = [0.3, 0.0, 0.1]
    geo = PairGeometry(T.copy(), "matches", "", points_1=X.copy(), pixels_1=np.zeros((len(X), 2)))
    prims = Primitives(
        centers=torch.tensor([[0.0, 0.0, 3.0]]), quats=torch.tensor([[1.0, 0.0, 0.0, 0.0]]),
        radii=torch.tensor([[0.5, 0.5]]), view=torch.zeros(1, dtype=torch.long),
        cell=torch.zeros(1, 2, dtype=torch.long), level=torch.zeros(1, dtype=torch.long), frame=0,
    )  # fmt: skip
    T_1_from = [torch.eye(4, dtype=torch.float64), torch.from_numpy(T.copy())]
    run = SimpleNamespace(n=2, twoview=[geo], options=ReconstructOptions(floor_prior=True), floor=None,
                          floor_scale=None, T_1_from=T_1_from, view_prims=[prims, prims])  # fmt: skip
    _floor_scale(run)
    assert run.floor is None and run.floor_scale["factor"] == 1.0
    assert run.floor_scale["reason"] == "no floor"
    assert torch.equal(run.T_1_from[1], torch.from_numpy(T)) and np.array_equal(geo.points_1, X)
    assert run.view_prims[0] is prims


def test_fusion_step_applies_one_factor_everywhere() -> None:
    from plana3r_core.options import ReconstructOptions
    from plana3r_core.pipeline import _floor_scale
    from plana3r_core.twoview.stage import PairGeometry

    run = _fusion_run(ReconstructOptions(floor_prior=True))
    geo, prims = run.twoview[0], run.view_prims[0]
    X, T = geo.points_1.copy(), geo.T_1_from_2.copy()
    _floor_scale(run)
    f = run.floor_scale["factor"]
    assert 1.05 < f < 1.0 / 0.8
    assert np.allclose(run.T_1_from[1][:3, 3].numpy(), T[:3, 3] * f)
    assert np.allclose(geo.T_1_from_2[:3, 3], T[:3, 3] * f) and np.allclose(geo.points_1, X * f)
    assert geo.scale == pytest.approx(0.32 * f)
    assert torch.allclose(run.view_prims[0].centers, prims.centers * f)
    assert torch.allclose(run.view_prims[0].radii, prims.radii * f)
    assert run.floor.height_m == pytest.approx(floor_from_points(X).height_m * f)
    assert run.floor_scale["fused_baseline_m"] == pytest.approx(np.linalg.norm(T[:3, 3]) * f)
    # off: the floor is still found (for the planes stage), the scale is untouched
    run2 = SimpleNamespace(
        **{**vars(run), "options": ReconstructOptions(), "floor": None, "floor_scale": None}
    )
    run2.twoview = [PairGeometry(T.copy(), "matches", "", points_1=X.copy(), pixels_1=np.zeros((len(X), 2)))]
    _floor_scale(run2)
    assert run2.floor is not None and run2.floor_scale is None


def _fusion_run(options):
    """The scene of test_fusion_step_applies_one_factor_everywhere, as a pipeline run (fresh copies)."""
    from plana3r_core.primitives import Primitives
    from plana3r_core.twoview.stage import PairGeometry

    rng = np.random.default_rng(4)
    X = _view(_room(rng, PRIOR.median_m), 10.0, rng) * 0.8
    T = np.eye(4)
    T[:3, 3] = [0.3, 0.0, 0.1]
    geo = PairGeometry(T.copy(), "matches", "", scale=0.32, points_1=X.copy(), pixels_1=np.zeros((len(X), 2)))
    prims = Primitives(
        centers=torch.tensor([[0.0, 1.0, 3.0], [0.5, -0.2, 2.0]], dtype=torch.float64),
        quats=torch.tensor([[1.0, 0.0, 0.0, 0.0], [0.9, 0.1, 0.3, 0.0]], dtype=torch.float64),
        radii=torch.tensor([[0.5, 0.4], [0.2, 0.3]], dtype=torch.float64),
        view=torch.zeros(2, dtype=torch.long), cell=torch.zeros(2, 2, dtype=torch.long),
        level=torch.zeros(2, dtype=torch.long), frame=0,
    )  # fmt: skip
    return SimpleNamespace(
        n=2, twoview=[geo], options=options, floor=None, floor_scale=None, scale=None,
        T_1_from=[torch.eye(4, dtype=torch.float64), torch.from_numpy(T.copy())],
        view_prims=[prims, prims.transformed(torch.from_numpy(T), new_frame=0)],
        stages=SimpleNamespace(timed=lambda name: contextlib.nullcontext()), k_uploaded=lambda k: np.eye(3),
    )  # fmt: skip


def test_floor_fusion_and_a_baseline_hint_scale_through_one_function(monkeypatch) -> None:
    """The floor fusion (`_floor_scale`) and the user's hint (`_scale`) multiply the scene through the same
    `scaling.rescale`; a baseline hint equal to the fused baseline gives the very same scene."""
    from plana3r_core import scaling
    from plana3r_core.options import ReconstructOptions
    from plana3r_core.pipeline import _floor_scale, _scale

    calls: list[float] = []
    real = scaling.rescale

    def spy(T_pairs, T_1_from, view_prims, sc):
        calls.append(sc.factor)
        return real(T_pairs, T_1_from, view_prims, sc)

    monkeypatch.setattr(scaling, "rescale", spy)
    fused = _fusion_run(ReconstructOptions(floor_prior=True))
    _floor_scale(fused)
    f = fused.floor_scale["factor"]
    assert f != 1.0 and calls == [f]
    hinted = _fusion_run(ReconstructOptions(scale={"baseline_m": fused.floor_scale["fused_baseline_m"]}))
    _scale(hinted)
    assert hinted.scale.source == scaling.BASELINE and calls == [f, pytest.approx(f)]
    for a, b in zip(fused.T_1_from, hinted.T_1_from, strict=True):
        assert torch.allclose(a, b)
    for a, b in zip(fused.view_prims, hinted.view_prims, strict=True):
        assert torch.allclose(a.centers, b.centers) and torch.allclose(a.radii, b.radii)
        assert torch.allclose(a.quats, b.quats)
    assert np.allclose(fused.twoview[0].T_1_from_2, hinted.twoview[0].T_1_from_2)
    assert np.allclose(fused.twoview[0].points_1, hinted.twoview[0].points_1)
