"""Close-up captures of desks and furniture (cameras.sample_close) and the objects on furniture tops
(clutter.add_tabletop), issue 17: the close-range views hand-held photos of desks have."""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np
import pytest
import torch

from plana3r_core.data import generate_pair
from plana3r_core.data.clutter import TOP_Z, add_tabletop, furniture_tops
from plana3r_core.data.scene import KIND_CAP, KIND_SPHERE, generate_scene
from plana3r_core.data.synthetic import SyntheticConfig
from plana3r_core.train.command import config_from_args, configure


def test_furniture_tops_are_upward_horizontal_and_not_doubled():
    found = 0
    for seed in range(12):
        scene = generate_scene(np.random.default_rng(seed))
        tops = furniture_tops(scene)
        found += len(tops)
        for i in tops:
            assert abs(scene.normals[i, 2]) > 0.99
            assert TOP_Z[0] <= scene.centers[i, 2] <= TOP_Z[1]
        xy = np.array([scene.centers[i, :2] for i in tops]).reshape(-1, 2)
        for a in range(len(tops)):  # a slab's top and bottom face: only the top is kept
            for b in range(a + 1, len(tops)):
                same_spot = np.linalg.norm(xy[a] - xy[b]) < 0.05
                assert not (same_spot and abs(scene.centers[tops[a], 2] - scene.centers[tops[b], 2]) < 0.1)
    assert found >= 10  # the generator's tables, cabinets, beds and boxes


def test_tabletop_objects_stand_on_a_top_inside_it():
    placed = 0
    for seed in range(8):
        rng = np.random.default_rng(seed)
        scene = generate_scene(rng)
        tops = furniture_tops(scene)
        out = add_tabletop(scene, np.random.default_rng([seed, 1]), (3, 6))
        if not tops:
            assert out is scene
            continue
        cl = out.clutter
        assert cl is not None
        for kind, c, r in zip(cl.kind, cl.center, cl.radius, strict=True):
            base_z = c[2] - r if kind == KIND_SPHERE else c[2]
            # on one of the tops: at its height, inside its extent
            ok = [
                abs(base_z - scene.centers[i, 2]) < 1e-9
                and abs((c - scene.centers[i]) @ scene.axis_u[i]) <= scene.half[i, 0] - r
                and abs((c - scene.centers[i]) @ scene.axis_v[i]) <= scene.half[i, 1] - r
                for i in tops
            ]
            assert any(ok)
            placed += 1
        caps = cl.plane_id[cl.kind == KIND_CAP]
        assert len(set(caps.tolist())) == len(caps) and (caps > scene.plane_id.max()).all()
    assert placed >= 10


def _stats(cfg: SyntheticConfig, seeds) -> tuple[np.ndarray, np.ndarray]:
    centre, base = [], []
    for s in seeds:
        p = generate_pair(s, cfg)
        H, W = p["depth"].shape[1:]
        centre.append(float(p["depth"][0, H // 2 - 8 : H // 2 + 8, W // 2 - 8 : W // 2 + 8].median()))
        base.append(float(p["T_1_from_2"][:3, 3].norm()))
    return np.array(centre), np.array(base)


def test_close_ups_look_at_things_from_close_range_and_move_little():
    cfg = SyntheticConfig()
    close = dataclasses.replace(
        cfg, camera=dataclasses.replace(cfg.camera, close_prob=1.0), tabletop_count=(2, 6)
    )
    seeds = range(7000, 7012)
    c_depth, c_base = _stats(close, seeds)
    d_depth, _ = _stats(cfg, seeds)
    # the camera stands 0.4-1.5 m from the point it aims at (the aim is jittered by a few cm)
    assert np.median(c_depth) < 1.5 and (c_depth < 2.2).all() and (c_depth > 0.25).all()
    assert (c_base <= 0.5 + 1e-6).all() and np.median(c_base) < 0.35
    assert np.median(d_depth) > 1.5 * np.median(c_depth)  # the default captures look across the room


def test_close_ups_off_by_default_leave_the_pairs_unchanged():
    cfg = SyntheticConfig()
    assert cfg.camera.close_prob == 0.0 and cfg.tabletop_count == (0, 0)
    other = dataclasses.replace(cfg, camera=dataclasses.replace(cfg.camera, close_distance=(0.2, 0.3)))
    a, b = generate_pair(7100, cfg), generate_pair(7100, other)
    assert torch.equal(a["rgb"], b["rgb"]) and torch.equal(a["T_1_from_2"], b["T_1_from_2"])


def _draws_before_first_camera(monkeypatch, cfg: SyntheticConfig) -> list[bool]:
    """Per attempt of generate_pair: whether the pair's generator moved between the room and camera 1."""
    import plana3r_core.data.synthetic as synthetic

    real_scene, real_first, marks = synthetic.generate_scene, synthetic.sample_first, []

    def scene(rng, scene_cfg):
        out = real_scene(rng, scene_cfg)
        marks.append(rng.bit_generator.state["state"]["state"])
        return out

    def first(scene_, rng, camera):
        marks.append(rng.bit_generator.state["state"]["state"] != marks.pop())
        return real_first(scene_, rng, camera)

    monkeypatch.setattr(synthetic, "generate_scene", scene)
    monkeypatch.setattr(synthetic, "sample_first", first)
    generate_pair(7100, cfg)
    return marks


def test_close_ups_off_make_no_draw(monkeypatch):
    """'No draw when off': with close_prob 0 the generator goes from the room straight to camera 1, so every
    pair is the one from before the option existed; any close_prob > 0 makes the extra draw (seen here)."""
    cfg = SyntheticConfig()
    off = _draws_before_first_camera(monkeypatch, cfg)
    assert off and not any(off)
    rare = dataclasses.replace(cfg, camera=dataclasses.replace(cfg.camera, close_prob=1e-12))
    on = _draws_before_first_camera(monkeypatch, rare)
    assert on and all(on)  # the check sees the draw


def test_train_options_set_close_ups_and_tabletop_objects(tmp_path):

    parser = argparse.ArgumentParser()
    configure(parser)
    args = parser.parse_args(["--out", str(tmp_path), "--close-ups", "0.3", "--tabletop", "2", "6"])
    cfg = config_from_args(args)
    assert cfg.data.camera.close_prob == 0.3 and cfg.data.tabletop_count == (2, 6)
    plain = config_from_args(parser.parse_args(["--out", str(tmp_path)]))
    assert plain.data.camera.close_prob == 0.0 and plain.data.tabletop_count == (0, 0)
    for bad in (["--close-ups", "1.5"], ["--tabletop", "5", "2"]):
        with pytest.raises(ValueError):
            config_from_args(parser.parse_args(["--out", str(tmp_path), *bad]))
