"""A fixed colour palette keyed by plane-instance id (the same id always gets the same colour, in every run).

Id 0 (non-planar / no instance) is black.  Ids 1..len(BASE) use a hand-picked table of well separated
colours; larger ids walk the hue circle by the golden angle at alternating saturation/value, which is a pure
function of the id (no random state anywhere).
"""

from __future__ import annotations

import colorsys
from functools import lru_cache

import numpy as np

# 24 distinct colours (a Kelly/Tableau-like set), RGB 0..255.
BASE: tuple[tuple[int, int, int], ...] = (
    (31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75),
    (227, 119, 194), (188, 189, 34), (23, 190, 207), (174, 199, 232), (255, 187, 120), (152, 223, 138),
    (255, 152, 150), (197, 176, 213), (196, 156, 148), (247, 182, 210), (219, 219, 141), (158, 218, 229),
    (0, 114, 178), (230, 159, 0), (0, 158, 115), (213, 94, 0), (204, 121, 167), (86, 180, 233),
)  # fmt: skip

_GOLDEN = 0.618033988749895


def colour(instance_id: int) -> tuple[int, int, int]:
    """RGB colour (0..255) of one instance id; 0 -> black."""
    i = int(instance_id)
    if i < 0:
        raise ValueError(f"instance id must be >= 0, got {i}")
    if i == 0:
        return (0, 0, 0)
    if i <= len(BASE):
        return BASE[i - 1]
    k = i - len(BASE)
    hue = (0.11 + k * _GOLDEN) % 1.0
    sat = (0.85, 0.55, 0.7)[k % 3]
    val = (0.95, 0.8, 0.65)[(k // 3) % 3]
    r, g, b = colorsys.hsv_to_rgb(hue, sat, val)
    return (round(r * 255), round(g * 255), round(b * 255))


def colours(ids: np.ndarray) -> np.ndarray:
    """[..., 3] uint8 colours for an integer array of ids (vectorised through a lookup table)."""
    ids = np.asarray(ids, dtype=np.int64)
    if ids.size == 0:
        return np.zeros((*ids.shape, 3), np.uint8)
    if ids.min() < 0:
        raise ValueError("instance ids must be >= 0")
    return lookup_table(int(ids.max()) + 1)[ids]


def lookup_table(n: int) -> np.ndarray:
    """[n, 3] uint8 table: row i is colour(i) (a read-only view of a cached table)."""
    size = 256
    while size < n:
        size *= 2
    return _table(size)[: max(n, 1)]


@lru_cache(maxsize=16)
def _table(size: int) -> np.ndarray:
    table = np.array([colour(i) for i in range(size)], dtype=np.uint8)
    table.setflags(write=False)
    return table
