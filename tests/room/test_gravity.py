"""Gravity from the photos' lines (room.lines, room.gravity, the pipeline's gravity step, result.json): a
synthetic room (plana3r_core.data) photographed by a tilted camera, whose true up and wall axes are known."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from plana3r_core.data.cameras import forward_from_angles, look_rotation, pose
from plana3r_core.data.scene import generate_scene
from plana3r_core.data.synthetic import render_view
from plana3r_core.room.frame import CAMERA_UP
from plana3r_core.room.gravity import GravityInputs, estimate_gravity
from plana3r_core.room.lines import detect_segments, interpretation_normals

K = np.array([[500.0, 0.0, 319.5], [0.0, 500.0, 239.5], [0.0, 0.0, 1.0]])
# (yaw offset from the room's diagonal, pitch, roll) in degrees: tilted cameras, none held upright
VIEWS = ((0.0, -15.0, 7.0), (28.0, -25.0, -5.0))


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return math.degrees(math.acos(min(1.0, abs(float(a @ b)) / np.linalg.norm(a) / np.linalg.norm(b))))


def _room(seed: int):
    """Two tilted 640x480 views of a synthetic room, with the truth in camera 1's frame."""
    rng = np.random.default_rng(seed)
    scene = generate_scene(rng)
    Lx, Ly, _ = scene.room
    images, Rs = [], []
    for dyaw, pitch, roll in VIEWS:
        fwd = forward_from_angles(math.atan2(Ly, Lx) + math.radians(dyaw), math.radians(pitch))
        R = look_rotation(fwd, math.radians(roll))  # R_world_from_cam (world z up)
        view = render_view(scene, K, pose(R, np.array([-0.2 * Lx, -0.2 * Ly, 1.5])), 480, 640, rng)
        images.append((view["rgb"].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8))
        Rs.append(R)
    truth = {
        "up": Rs[0].T @ np.array([0.0, 0.0, 1.0]),
        "axes": [Rs[0].T @ np.array([1.0, 0.0, 0.0]), Rs[0].T @ np.array([0.0, 1.0, 0.0])],
        "R_1_from_2": Rs[0].T @ Rs[1],
    }
    return images, truth


@pytest.fixture(scope="module")
def room():
    return _room(0)


def test_interpretation_normal_is_orthogonal_to_the_3d_line():
    d = np.array([0.2, -1.0, 0.3])  # a 3D line X = X0 + t d in the camera frame
    X0 = np.array([0.5, 0.4, 3.0])
    pts = np.stack([X0, X0 + 0.8 * d])
    px = pts[:, :2] / pts[:, 2:] * [K[0, 0], K[1, 1]] + K[:2, 2]
    n = interpretation_normals(px[:1], px[1:], K)[0]
    assert abs(n @ d) / np.linalg.norm(d) < 1e-9 and abs(n @ X0) / np.linalg.norm(X0) < 1e-9


def test_tilted_camera_in_a_synthetic_room_gravity_within_one_degree(room):
    images, truth = room
    assert _angle_deg(CAMERA_UP, truth["up"]) > 15.0  # the camera is not held upright
    segs = [detect_segments(im, K) for im in images]
    one = estimate_gravity(GravityInputs(segs[:1], [np.eye(3)]))
    both = estimate_gravity(GravityInputs(segs, [np.eye(3), truth["R_1_from_2"]]))
    for g in (one, both):
        assert g.source == "lines" and g.n_segments >= 8 and g.confidence > 0.2
        assert _angle_deg(g.up, truth["up"]) < 1.0
        assert g.up @ truth["up"] > 0  # up, not down
        assert len(g.axes) >= 1
        for a in g.axes:  # each reported axis is one of the room's wall directions
            assert min(_angle_deg(a, t) for t in truth["axes"]) < 2.0
            assert abs(a @ g.up) < 1e-6
    assert both.n_segments > one.n_segments  # view 2's lines joined the vote through the rotation


def test_a_wrong_relative_rotation_is_not_fused_blindly(room):
    """View 2 through a rotation 30 degrees off: its lines do not meet at view 1's vertical, so the fused
    estimate must still come from view 1's own support (and stay within a degree)."""
    images, truth = room
    segs = [detect_segments(im, K) for im in images]
    a = math.radians(30.0)
    off = np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])
    g = estimate_gravity(GravityInputs(segs, [np.eye(3), off @ truth["R_1_from_2"]]))
    assert _angle_deg(g.up, truth["up"]) < 1.0
    assert g.extras["views_fused"] == [0] and "view(s) 2 not fused" in g.reason
    assert g.extras["view_vertical_deg"][1] > 20.0  # the check of the pose: view 2's vertical is elsewhere
    ok = estimate_gravity(GravityInputs(segs, [np.eye(3), truth["R_1_from_2"]]))
    assert ok.extras["views_fused"] == [0, 1] and ok.extras["view_vertical_deg"][1] < 1.0


def _blank_wall() -> np.ndarray:
    rng = np.random.default_rng(3)
    grey = 150 + rng.normal(0, 2.0, (480, 640))  # a plain painted wall: sensor noise, no edges
    return np.repeat(np.clip(grey, 0, 255).astype(np.uint8)[..., None], 3, axis=2)


def test_blank_wall_falls_back_to_upright_or_network_with_the_reason():
    segs = [detect_segments(_blank_wall(), K)]
    g = estimate_gravity(GravityInputs(segs, [np.eye(3)]))
    assert g.source == "none" and g.confidence == 0.0
    np.testing.assert_array_equal(g.up, CAMERA_UP)
    assert "segment" in g.reason and "upright" in g.reason
    floor_up = np.array([0.05, -0.9, -0.43]) / np.linalg.norm([0.05, -0.9, -0.43])
    g = estimate_gravity(GravityInputs(segs, [np.eye(3)], floor_normal=floor_up, floor_height_m=1.4))
    assert g.source == "floor" and "floor" in g.reason and "segment" in g.reason and g.floor_height_m == 1.4
    np.testing.assert_allclose(g.up, floor_up, atol=1e-12)
    np.testing.assert_allclose(g.T_world_from_1[:3, :3] @ floor_up, [0.0, 0.0, 1.0], atol=1e-9)
    floor_like = np.array([[0.0, -0.98, -0.2]]) / np.linalg.norm([0.0, -0.98, -0.2])
    g = estimate_gravity(GravityInputs(segs, [np.eye(3)], network_normals=floor_like, network_areas=[1.0]))
    assert g.source == "network" and "network" in g.reason and "segment" in g.reason
    np.testing.assert_allclose(g.up, floor_like[0], atol=1e-9)


@pytest.fixture(scope="module")
def recon_room(room):
    from plana3r_core.model import load_model
    from plana3r_core.options import ReconstructOptions
    from plana3r_core.pipeline import reconstruct

    images, truth = room
    return reconstruct(images, [K, K], load_model("tiny"), ReconstructOptions()), truth


def test_pipeline_result_json_gravity_equals_the_room_truth(recon_room):
    from plana3r_core.export.summary import summary_json

    recon, truth = recon_room
    assert recon.gravity is not None and "gravity" in recon.timings_ms
    out = json.loads(summary_json(recon))
    g = out["gravity"]
    assert g["source"] == "lines" and g["n_segments"] >= 8 and 0 < g["confidence"] <= 1 and g["reason"]
    up = np.array(g["up"])
    assert _angle_deg(up, truth["up"]) < 1.0 and up @ truth["up"] > 0
    T = np.array(g["T_world_from_1"])
    np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-9)
    assert _angle_deg(T[:3, :3] @ truth["up"], np.array([0.0, 0.0, 1.0])) < 1.0  # true up -> world z
    for a in g["axes"]:
        assert min(_angle_deg(np.array(a), t) for t in truth["axes"]) < 2.0
    assert out["timings_ms"]["gravity"] > 0
    assert all(p["kind"] in ("floor", "ceiling", "wall", "other") for p in out["planes"])


def test_single_blank_image_runs_and_says_why():
    from plana3r_core.export.summary import build_summary
    from plana3r_core.model import load_model
    from plana3r_core.options import ReconstructOptions
    from plana3r_core.pipeline import reconstruct

    recon = reconstruct([_blank_wall()], [K], load_model("tiny"), ReconstructOptions())
    g = build_summary(recon).gravity
    assert g is not None and g.source in ("none", "network") and "segment" in g.reason
    off = reconstruct([_blank_wall()], [K], load_model("tiny"), ReconstructOptions(gravity=False))
    assert off.gravity is None and build_summary(off).gravity is None and "gravity" not in off.timings_ms
