"""`SyntheticConfig.texture_scale`: the procedural textures' sizes scaled (issue 17), to ask whether their
apparent size in the image is a ruler for the distance.  `scripts/research/scene_scale.py --texture-scale F`
measures how much the network reads depth off it (docs/model_tiny.md, "Sixth session": not at all)."""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from plana3r_core.data import generate_pair
from plana3r_core.data.cameras import look_rotation, pose
from plana3r_core.data.raycast import raycast
from plana3r_core.data.scene import generate_scene
from plana3r_core.data.shading import albedo
from plana3r_core.data.synthetic import SyntheticConfig


def test_a_texture_f_times_larger_looks_the_same_from_f_times_farther():
    """Every metric length of the procedural textures scales with `texture_scale`: the albedo at surface
    coordinates 2·(u, v) with factor 2 equals the albedo at (u, v) with factor 1, on every pattern."""
    scene = generate_scene(np.random.default_rng(7))
    T = pose(look_rotation(np.array([1.0, 0.5, -0.4])), np.array([-0.8, -0.6, 1.4]))
    K = np.array([[200.0, 0, 63.5], [0, 200.0, 47.5], [0, 0, 1]])
    hits = raycast(scene, K, T, 96, 128)
    assert (hits.rect >= 0).all()
    patterns = set(scene.surface_material()[hits.rect.reshape(-1).numpy(), 0].astype(int).tolist())
    assert len(patterns) >= 3  # the view shows several kinds of texture
    base = albedo(scene, hits)
    twice = dataclasses.replace(scene, texture_scale=2.0)
    doubled = albedo(twice, dataclasses.replace(hits, local=2 * hits.local))
    torch.testing.assert_close(doubled, base, atol=1e-6, rtol=0)
    # and the factor does change the image at the same surface coordinates
    assert (albedo(twice, hits) - base).abs().mean() > 0.01


def test_texture_scale_changes_only_the_look():
    plain = SyntheticConfig()
    for seed, f in ((11, 0.33), (12, 3.0)):
        a, b = generate_pair(seed, plain), generate_pair(seed, dataclasses.replace(plain, texture_scale=f))
        for key in ("depth", "normal", "plane_id", "K", "T_1_from_2"):
            assert torch.equal(a[key], b[key]), key  # geometry and ground truth bit for bit
        assert (a["rgb"] - b["rgb"]).abs().mean() > 0.005


def test_larger_textures_have_less_fine_detail():
    """On the photographed view: the mean |horizontal gradient| inside planes falls as the textures grow."""
    grads = []
    for f in (0.33, 3.0):
        s = generate_pair(21, dataclasses.replace(SyntheticConfig(), texture_scale=f))
        rgb, pid = s["rgb"][0], s["plane_id"][0]
        inside = pid[:, 1:] == pid[:, :-1]
        grads.append(float((rgb[:, :, 1:] - rgb[:, :, :-1]).abs().mean(0)[inside].mean()))
    assert grads[0] > 1.3 * grads[1]
