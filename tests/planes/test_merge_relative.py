"""The merge's relative distance thresholds (MergeOptions.distance_rel / fine_distance_rel): depth noise that
grows with depth splits a long floor with the fixed thresholds, not with the relative ones; a table top 0.7 m
above the floor stays apart with both."""

from __future__ import annotations

import numpy as np
import torch

from bench.scenes import Patch, tile_patch, to_primitives
from plana3r_core.options import MergeOptions
from plana3r_core.planes.merge import merge_primitives


def _floor_and_table(seed: int = 0):
    """A floor 1.4 m below camera 1 from 1 to 9 m ahead and a table top 0.7 m above it, every primitive moved
    along its normal by noise of 4 % of its distance from the camera (a network's depth error)."""
    floor = tile_patch(Patch((0.0, 1.4, 5.0), (1, 0, 0), (0, 0, 1), 3.0, 8.0), 10, 32)
    table = tile_patch(Patch((0.5, 0.7, 2.0), (1, 0, 0), (0, 0, 1), 1.0, 0.8), 4, 4, cell0=100)
    rng = np.random.default_rng(seed)
    for part in (floor, table):
        r = np.linalg.norm(part["centers"], axis=1)
        part["centers"] = part["centers"] + (rng.normal(0, 0.04, len(r)) * r)[:, None] * part["R"][:, :, 2]
    return to_primitives([floor, table], dtype=torch.float64), len(floor["centers"])


def test_relative_thresholds_keep_a_noisy_floor_whole_and_the_table_apart() -> None:
    prims, n_floor = _floor_and_table()
    fixed = merge_primitives(prims, MergeOptions())
    rel = merge_primitives(prims, MergeOptions(distance_rel=0.1, fine_distance_rel=0.05))
    for res in (fixed, rel):  # the table never joins the floor (0.7 m apart, about 0.2 m noise there)
        floor_ids = set(res.primitive_plane[:n_floor].tolist()) - {0}
        table_ids = set(res.primitive_plane[n_floor:].tolist()) - {0}
        assert not floor_ids & table_ids
    n_fixed = len(set(fixed.primitive_plane[:n_floor].tolist()) - {0})
    ids, counts = np.unique(rel.primitive_plane[:n_floor], return_counts=True)
    assert n_fixed >= 3  # the fixed 0.1 m / 0.05 m split the far floor
    assert counts.max() >= 0.9 * n_floor  # one instance holds nearly all of it with the relative ones


def test_zero_relative_thresholds_are_the_fixed_merge() -> None:
    prims, _ = _floor_and_table(seed=1)
    a = merge_primitives(prims, MergeOptions())
    b = merge_primitives(prims, MergeOptions(distance_rel=0.0, fine_distance_rel=0.0))
    np.testing.assert_array_equal(a.primitive_plane, b.primitive_plane)
