"""The user's scale hint (options.scale, plana3r_core.scaling) on synthetic rooms of known scale."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError

from plana3r_core import scaling
from plana3r_core.export.summary import build_summary
from plana3r_core.metrics import relative_pose_error
from plana3r_core.model import load_model
from plana3r_core.options import ReconstructOptions, ScaleHint, ScaleHintError
from plana3r_core.pipeline import reconstruct


@pytest.fixture(scope="module")
def model():
    return load_model("tiny")


@pytest.fixture(scope="module")
def room(hint_room) -> dict:
    return hint_room


@pytest.fixture(scope="module")
def plain(model, room):
    return reconstruct(room["images"], room["K"], model, ReconstructOptions(refine=False))


def _opts(**scale) -> ReconstructOptions:
    """The scale step alone: no refinement, no depth-shape step (tests/twoview/test_shape.py tests that)."""
    return ReconstructOptions(refine=False, depth_shape="off", scale=scale)


def _depth_ratio(a, b) -> float:
    ok = (a > 0) & (b > 0)
    return float(np.median(a[ok] / b[ok]))


def _assert_true_depth(r, room, rel: float) -> None:
    """Every view's median depth is the room's true depth (within `rel`)."""
    for v, view in enumerate(r.views):
        assert _depth_ratio(view.depth, room["depth"][v]) == pytest.approx(1.0, rel=rel), v


def _abs_rel(r, room) -> list[float]:
    out = []
    for v, view in enumerate(r.views):
        ok = (view.depth > 0) & (room["depth"][v] > 0)
        out.append(float(np.mean(np.abs(view.depth[ok] - room["depth"][v][ok]) / room["depth"][v][ok])))
    return out


def _shaped(**scale) -> ReconstructOptions:
    """The hint with the depth-shape step (the default with a hint), no refinement."""
    return ReconstructOptions(refine=False, scale=scale)


def test_baseline_hint_sets_translation_and_depth(model, room, plain) -> None:
    b = float(np.linalg.norm(room["T_1_from_2"][:3, 3]))
    r = reconstruct(room["images"], room["K"], model, _opts(baseline_m=b))
    t, t_net = r.views[1].T_1_from_k[:3, 3], plain.views[1].T_1_from_k[:3, 3]
    assert np.linalg.norm(t) == pytest.approx(b, rel=0.01)
    factor = b / np.linalg.norm(t_net)
    assert abs(factor - 1) > 0.05  # the network's scale is off: the hint changes something
    # the depth against the room's: with the scale step alone it is the network's depth shape (21-26 % too
    # deep on this room, docs/api.md "Known scale"); the depth-shape step (default with a hint) brings it to
    # 3.0 / 4.5 % (measured, views 1 / 2)
    _assert_true_depth(reconstruct(room["images"], room["K"], model, _shaped(baseline_m=b)), room, rel=0.06)
    np.testing.assert_allclose(r.views[1].T_1_from_k[:3, :3], plain.views[1].T_1_from_k[:3, :3], atol=1e-9)
    assert relative_pose_error(r.views[1].T_1_from_k, room["T_1_from_2"]).translation_m < 0.05 * b
    s = build_summary(r)
    assert s.scale_source == "baseline" and s.scale_warning is None
    assert s.scale.hint_m == pytest.approx(b) and s.scale.network_m == pytest.approx(np.linalg.norm(t_net))
    assert s.scale.ratio == pytest.approx(factor)
    assert build_summary(plain).scale_source == "network" and build_summary(plain).scale.hint_m is None


def _gt_point(room, v: int, x: int, y: int) -> np.ndarray:
    z = room["depth"][v][y, x]
    return z * np.linalg.solve(room["K"][v], [x, y, 1.0])


KD_P, KD_Q = (120, 220), (40, 100)  # on textured surfaces both photos see: matched points around each


def test_known_distance_hint(model, room) -> None:
    """The true distance between two points with matched points around them gives the room's scale: the
    points within 2 % of their true 3-D position, the translation within 4 % of the true baseline (measured
    0.982: the matched pose's direction is 0.6 deg off, which puts the triangulated depth, and so the
    points, 1.8 % off that baseline; docs/api.md "Known scale"); the median depth with the defaults (depth
    shape, no refinement since Run 11) within 3 % (measured 1.026), with the refinement on within 1.5 %
    (measured 0.999 / 1.009)."""
    d = float(np.linalg.norm(_gt_point(room, 0, *KD_P) - _gt_point(room, 0, *KD_Q)))
    hint = {"known_distance": {"p": KD_P, "q": KD_Q, "distance_m": d}}
    r = reconstruct(room["images"], room["K"], model, _opts(**hint))
    s = build_summary(r)
    assert s.scale_source == "known_distance" and s.scale_warning is None
    assert s.scale.factor == pytest.approx(d / s.scale.network_m) and s.scale.hint_m == d
    for X, xy in zip(s.scale.points_m, (KD_P, KD_Q), strict=True):
        np.testing.assert_allclose(X, _gt_point(room, 0, *xy), rtol=0.02)
    b = float(np.linalg.norm(room["T_1_from_2"][:3, 3]))
    assert np.linalg.norm(r.views[1].T_1_from_k[:3, 3]) == pytest.approx(b, rel=0.04)
    full = reconstruct(room["images"], room["K"], model, ReconstructOptions(scale=hint))
    assert np.linalg.norm(full.views[1].T_1_from_k[:3, 3]) == pytest.approx(b, rel=0.04)
    _assert_true_depth(full, room, rel=0.03)
    refined = reconstruct(room["images"], room["K"], model, ReconstructOptions(scale=hint, refine=True))
    _assert_true_depth(refined, room, rel=0.015)


def test_known_distance_on_an_uncertain_surface_says_so(model, room) -> None:
    """q on the box top, which no matched point covers (the nearest 57 px away, on the wall 3 m behind it):
    its depth is the network's (1.75x the true one here), and scale_warning says so."""
    p, q = (60, 120), (260, 100)
    d = float(np.linalg.norm(_gt_point(room, 0, *p) - _gt_point(room, 0, *q)))
    s = build_summary(reconstruct(room["images"], room["K"], model,
                                  _opts(known_distance={"p": p, "q": q, "distance_m": d})))  # fmt: skip
    assert s.scale_source == "known_distance"
    assert "point q [260.0, 100.0]" in s.scale_warning and "point p" not in s.scale_warning
    assert "matched points within" in s.scale_warning
    np.testing.assert_allclose(s.scale.points_m[0], _gt_point(room, 0, *p), rtol=0.02)  # p is matched


def _depth_point(view, x: int, y: int) -> np.ndarray:
    return view.depth[y, x] * np.linalg.solve(view.K, [x, y, 1.0])


def test_known_distance_with_one_view(model, room) -> None:
    """One photo: the factor is the true distance over the distance of the network's depth map at p and q
    (its own render, not the hint's code), it is not 1, and after it the depth map measures the true
    distance; both points are flagged (no matches check their depth)."""
    p, q = KD_P, KD_Q
    d = float(np.linalg.norm(_gt_point(room, 0, *p) - _gt_point(room, 0, *q)))
    one = reconstruct(room["images"][:1], room["K"][:1], model, ReconstructOptions())
    d_net = float(np.linalg.norm(_depth_point(one.views[0], *p) - _depth_point(one.views[0], *q)))
    hint = {"known_distance": {"p": p, "q": q, "distance_m": d}}
    r = reconstruct(room["images"][:1], room["K"][:1], model, ReconstructOptions(scale=hint))
    s = build_summary(r)
    assert s.scale_source == "known_distance" and "one view" in s.scale_warning
    assert s.scale.factor == pytest.approx(d / d_net, rel=0.03) and abs(s.scale.factor - 1) > 0.05
    d_after = float(np.linalg.norm(_depth_point(r.views[0], *p) - _depth_point(r.views[0], *q)))
    assert d_after == pytest.approx(d, rel=0.03)


def test_known_distance_on_no_plane_keeps_the_network_scale(model, room, plain) -> None:
    """A real run with p where nothing is drawn (the plain run's own render has no coverage in the 3 x 3
    pixels around it): the network's scale is kept and the warning says why."""
    from scipy.ndimage import maximum_filter

    ys, xs = np.nonzero(maximum_filter(plain.views[0].alpha, size=3) < 0.5)
    assert len(xs), "the room's render covers every pixel: pick another room"
    p = [int(xs[0]), int(ys[0])]
    r = reconstruct(room["images"], room["K"], model,
                    _opts(known_distance={"p": p, "q": [300, 200], "distance_m": 2.0}))  # fmt: skip
    s = build_summary(r)
    assert s.scale_source == "network" and "falls on no plane" in s.scale_warning
    np.testing.assert_array_equal(r.views[0].depth, plain.views[0].depth)


def _poses(room, convention: str = "opencv") -> list[list[list[float]]]:
    flip = scaling.CV_FROM_GL if convention == "arkit" else np.eye(4)  # its own inverse
    return [(T @ flip).tolist() for T in room["T_world_from_cam"]]


@pytest.mark.parametrize("convention", ["opencv", "arkit"])
def test_poses_hint_takes_the_device_poses(model, room, plain, convention) -> None:
    r = reconstruct(
        room["images"], room["K"], model, _opts(poses=_poses(room, convention), convention=convention)
    )
    np.testing.assert_allclose(r.views[1].T_1_from_k, room["T_1_from_2"], atol=1e-6)
    e = relative_pose_error(r.views[1].T_1_from_k, room["T_1_from_2"])
    assert e.rotation_deg < 0.02 and e.translation_m < 1e-5  # arccos of float32 GT round-off
    # the depth against the room's, with the depth-shape step (default with a hint): 1.9 / 3.9 % (measured)
    shaped = _shaped(poses=_poses(room, convention), convention=convention)
    _assert_true_depth(reconstruct(room["images"], room["K"], model, shaped), room, rel=0.05)
    s = build_summary(r)
    assert s.scale_source == "poses" and s.scale_warning is None
    (check,) = s.scale.pose_checks
    assert not check.contradicted and check.rotation_diff_deg < 2 and check.direction_diff_deg < 10
    assert s.views[1].twoview.matches > 0  # the matches are still computed and reported


def test_poses_hint_refines_the_planes(model, room) -> None:
    on = ReconstructOptions(scale={"poses": _poses(room)}, refine=True)
    r = reconstruct(room["images"], room["K"], model, on)
    off = reconstruct(room["images"], room["K"], model,
                      ReconstructOptions(scale={"poses": _poses(room)}, refine=False))  # fmt: skip
    assert r.timings_ms["refine"] > 0
    for a, b in zip(_abs_rel(r, room), _abs_rel(off, room), strict=True):  # against the room's depth
        assert a < b


def _rot_x(deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    T = np.eye(4)
    T[1:3, 1:3] = [[c, -s], [s, c]]
    return T


def test_device_pose_20_degrees_off_is_flagged(model, room) -> None:
    poses = [room["T_world_from_cam"][0], room["T_world_from_cam"][1] @ _rot_x(20.0)]
    on = ReconstructOptions(scale={"poses": [p.tolist() for p in poses]}, refine=True)
    r = reconstruct(room["images"], room["K"], model, on)
    s = build_summary(r)
    (check,) = s.scale.pose_checks
    assert check.contradicted and check.rotation_diff_deg == pytest.approx(20.0, abs=2.0)
    assert "contradict" in s.scale_warning and s.scale_source == "poses"
    hint = {"poses": [p.tolist() for p in poses]}
    off = reconstruct(room["images"], room["K"], model, ReconstructOptions(refine=False, scale=hint))
    np.testing.assert_array_equal(r.views[0].depth, off.views[0].depth)  # a contradicted pair is not refined
    np.testing.assert_allclose(r.views[1].T_1_from_k, np.linalg.inv(poses[0]) @ poses[1], atol=1e-6)


def test_hints_with_three_views(model, room) -> None:
    """Each view's depth is a plain three-view run's times the factor of the pair that brought it in (view 1:
    pair 1-2), and the two pairs' factors differ (so a view on the other's factor would fail)."""
    images, Ks = (
        [room["images"][0], room["images"][1], room["images"][0]],
        [room["K"][0], room["K"][1], room["K"][0]],
    )
    b = float(np.linalg.norm(room["T_1_from_2"][:3, 3]))
    plain = reconstruct(images, Ks, model, ReconstructOptions(refine=False, depth_shape="off"))
    Tp = [v.T_1_from_k for v in plain.views]
    net = [np.linalg.norm(Tp[1][:3, 3]), np.linalg.norm((np.linalg.inv(Tp[1]) @ Tp[2])[:3, 3])]
    r = reconstruct(images, Ks, model, _opts(baseline_m=[b, 2 * b]))
    T = [v.T_1_from_k for v in r.views]
    assert np.linalg.norm(T[1][:3, 3]) == pytest.approx(b, rel=0.01)
    assert np.linalg.norm((np.linalg.inv(T[1]) @ T[2])[:3, 3]) == pytest.approx(2 * b, rel=0.01)
    factors = [b / net[0], 2 * b / net[1]]
    assert abs(factors[1] / factors[0] - 1) > 0.5
    for k, f in enumerate([factors[0], factors[0], factors[1]]):
        assert _depth_ratio(r.views[k].depth, plain.views[k].depth) == pytest.approx(f, rel=0.01), k
    assert len(build_summary(r).scale.pair_factors) == 2
    Tw = room["T_world_from_cam"]
    r = reconstruct(images, Ks, model, _opts(poses=[Tw[0].tolist(), Tw[1].tolist(), Tw[0].tolist()]))
    np.testing.assert_allclose(r.views[2].T_1_from_k, np.eye(4), atol=1e-6)
    np.testing.assert_allclose(r.views[1].T_1_from_k, room["T_1_from_2"], atol=1e-6)
    s = build_summary(r)
    assert [c.contradicted for c in s.scale.pose_checks] == [False, False]
    dev = [b / net[0], b / net[1]]  # each pair's device baseline over the plain run's
    for k, f in enumerate([dev[0], dev[0], dev[1]]):
        assert _depth_ratio(r.views[k].depth, plain.views[k].depth) == pytest.approx(f, rel=0.01), k


I4 = np.eye(4).tolist()


@pytest.mark.parametrize(
    ("scale", "field"),
    [
        ({"baseline_m": float("nan")}, "baseline_m"),
        ({"baseline_m": float("inf")}, "baseline_m"),
        ({"baseline_m": 0.0}, "baseline_m"),
        ({"baseline_m": -0.5}, "baseline_m"),
        ({"baseline_m": 1e4}, "baseline_m"),
        ({"baseline_m": [0.3, -1.0]}, "baseline_m"),
        ({"known_distance": {"p": [1, 1], "q": [100, 100], "distance_m": 0}}, "known_distance.distance_m"),
        ({"known_distance": {"p": [1, 1], "q": [100, 100], "distance_m": 1e9}}, "known_distance.distance_m"),
        ({"known_distance": {"p": [10, 10], "q": [12, 11], "distance_m": 1.0}}, "known_distance"),
        ({"known_distance": {"p": [float("nan"), 1], "q": [12, 11], "distance_m": 1.0}}, "known_distance.p"),
        ({"poses": [I4]}, "poses"),
        ({"poses": [I4, (2 * np.eye(4)).tolist()]}, "poses"),
        ({"poses": [I4, [[1, 0.5, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]]}, "poses"),
        ({"poses": [I4, [[1, 0, 0, float("nan")], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]]}, "poses"),
        ({"baseline_m": 0.3, "poses": [I4, I4]}, "scale"),
        ({}, "scale"),
        ({"baseline_m": 0.3, "convention": "arkit"}, "scale"),
    ],
)
def test_bad_hints_are_refused_naming_the_field(scale, field) -> None:
    with pytest.raises(ValidationError) as err:
        ReconstructOptions(scale=scale)
    locs = [".".join(str(x) for x in e["loc"]) for e in err.value.errors()]
    assert any(loc == (field if field == "scale" else f"scale.{field}") for loc in locs), locs


@pytest.mark.parametrize(
    ("scale", "sizes", "field"),
    [
        ({"baseline_m": [0.3, 0.2]}, [(320, 240)] * 2, "scale.baseline_m"),
        ({"baseline_m": 0.3}, [(320, 240)], "scale.baseline_m"),
        ({"poses": [I4, I4]}, [(320, 240)] * 3, "scale.poses"),
        ({"known_distance": {"p": [330, 10], "q": [10, 10], "distance_m": 1}}, [(320, 240)] * 2,
         "scale.known_distance.p"),
        ({"known_distance": {"p": [3, 10], "q": [10, -5], "distance_m": 1}}, [(320, 240)] * 2,
         "scale.known_distance.q"),
        ({"known_distance": {"view": 2, "p": [3, 10], "q": [10, 50], "distance_m": 1}}, [(320, 240)] * 2,
         "scale.known_distance.view"),
    ],
)  # fmt: skip
def test_hints_that_do_not_fit_the_views(scale, sizes, field) -> None:
    with pytest.raises(ScaleHintError) as err:
        ScaleHint.model_validate(scale).check_views(sizes)
    assert err.value.field == field and str(err.value).startswith(field)


def test_reconstruct_refuses_a_hint_that_does_not_fit(model, room) -> None:
    with pytest.raises(ValueError, match="scale.known_distance.p"):
        reconstruct(room["images"], room["K"], model,
                    _opts(known_distance={"p": [400, 10], "q": [10, 10], "distance_m": 1}))  # fmt: skip
