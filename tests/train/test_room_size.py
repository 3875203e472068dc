"""`--room-size`: larger synthetic rooms (halls, corridors), issue 17: a quarter of the demon_tum_rgbd pairs
look at scenes whose median depth is above 3.9 m, which 3-7 m rooms rarely give."""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np
import pytest

from plana3r_core.data import generate_pair
from plana3r_core.data.scene import SceneConfig, generate_scene
from plana3r_core.data.synthetic import SyntheticConfig
from plana3r_core.train.command import config_from_args, configure


def _args(tmp_path, *extra: str):
    parser = argparse.ArgumentParser()
    configure(parser)
    return config_from_args(parser.parse_args(["--out", str(tmp_path), *extra]))


def test_train_option_sets_the_room_size(tmp_path):
    assert _args(tmp_path).data.scene.room_size == SceneConfig().room_size == (3.0, 7.0)
    cfg = _args(tmp_path, "--synthetic", "real-stats", "--room-size", "3", "12")
    assert cfg.data.scene.room_size == (3.0, 12.0)
    assert cfg.data.scene.room_height == (2.4, 3.0)  # the rest of real-stats' scene is kept
    for bad in (["--room-size", "8", "4"], ["--room-size", "1", "5"]):
        with pytest.raises(ValueError):
            _args(tmp_path, *bad)


def test_rooms_span_the_configured_sizes():
    cfg = dataclasses.replace(SceneConfig(), room_size=(9.0, 12.0))
    for seed in range(4):
        Lx, Ly, _ = generate_scene(np.random.default_rng(seed), cfg).room
        assert 9.0 <= Lx <= 12.0 and 9.0 <= Ly <= 12.0


def test_large_rooms_give_valid_pairs_with_farther_views():
    small = SyntheticConfig()
    large = dataclasses.replace(small, scene=dataclasses.replace(small.scene, room_size=(10.0, 12.0)))
    medians = {}
    for name, cfg in (("small", small), ("large", large)):
        m = []
        for seed in range(6):
            s = generate_pair(500 + seed, cfg)
            d = s["depth"][0].numpy()
            assert (d > 0).mean() > 0.9  # the camera is inside the room and sees its surfaces
            m.append(np.median(d[d > 0]))
        medians[name] = np.median(m)
    assert medians["large"] > 1.3 * medians["small"]
