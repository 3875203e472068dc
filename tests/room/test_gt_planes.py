"""Ground-truth planes and the true floor normal fitted to depth (evaluation.gt_planes), against a synthetic
room whose planes and up direction are known exactly."""

from __future__ import annotations

import math

import numpy as np
import pytest

from plana3r_core.data.synthetic import generate_pair
from plana3r_core.evaluation.gt_planes import gt_planes, true_floor_normal


def _view(seed: int):
    p = generate_pair(seed)
    up = p["T_world_from_cam"][0, :3, :3].double().numpy().T @ np.array([0.0, 0.0, 1.0])
    return p["depth"][0].double().numpy(), p["K"][0].double().numpy(), p["plane_id"][0].numpy(), up


@pytest.fixture(scope="module")
def view():
    return _view(2_000_000_007)  # camera 1 pitched 31.6 degrees from upright, the floor 42 % of the view


def test_gt_planes_follow_the_true_planes(view):
    depth, K, true_id, _ = view
    fit = gt_planes(depth, K)
    assert fit.labels.shape == depth.shape and len(fit.normals) == len(fit.offsets) >= 3
    np.testing.assert_allclose(np.linalg.norm(fit.normals, axis=1), 1.0, atol=1e-9)
    labelled = fit.labels > 0
    assert labelled.mean() > 0.6
    on_one = 0  # the labelled pixels of each fitted plane lie on one true plane
    for k in range(1, len(fit.normals) + 1):
        on_one += np.bincount(true_id[fit.labels == k]).max()
    assert on_one / labelled.sum() > 0.97
    v, u = np.nonzero(labelled)  # the labelled pixels lie on their plane
    X = (
        np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u, float)], 1)
        * depth[v, u, None]
    )
    n = fit.normals[fit.labels[v, u] - 1]
    assert np.median(np.abs((X * n).sum(1) - fit.offsets[fit.labels[v, u] - 1])) < 0.01


def test_true_floor_normal_is_the_room_up(view):
    depth, K, _, up = view
    n = true_floor_normal(depth, K)
    assert n is not None and math.degrees(math.acos(min(1.0, float(n @ up)))) < 0.5
    wall = np.full_like(depth, 2.0)  # a wall facing the camera: no horizontal surface
    assert true_floor_normal(wall, K) is None


def test_a_floor_past_the_upright_gate_is_refused_not_bent_into_it():
    depth, K, _, up = _view(
        2_000_000_003
    )  # camera pitched 36.5 degrees: the floor is past the 35 degree gate
    assert math.degrees(math.acos(-up[1])) > 35.0
    assert true_floor_normal(depth, K) is None
