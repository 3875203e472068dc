"""What each merged plane is in the room: floor, ceiling, wall or other (`PlaneInstance.kind`).

Called by the plane stage (`planes.stage.build_planes`) after the merge, with the scene's gravity (view 1's
camera frame).  Planes n·X + offset = 0 with the normal facing the cameras, so for an up-facing plane below
camera 1 `offset / (n·up)` is camera 1's height above it.

* **horizontal**: the normal within `HORIZONTAL_DEG` of ±up; **vertical**: within `VERTICAL_DEG` of
  horizontal (|n·up| <= sin).  With snapping on (room.snap) the normals of the room's planes are exactly on
  the axes; without it these tolerances decide.
* **floor**: the *lowest* large up-facing horizontal plane below camera 1 that some view shows (pixels in
  the segmentation: a plane hidden behind others in every view is not the floor): its area at least
  `FLOOR_AREA_RATIO` × height² (the planes detector's rule of twoview.floor), the largest height wins, so a
  desk or a table top seen together with the floor is not the floor (it is higher).  One instance: the plane
  stage merges the primitives on that plane into it (`planes.merge.floor_members`) and segments the views
  again before the kinds are given.
  A close-up of a desk with no floor in view makes the desk the floor: nothing in one plane says otherwise.
* **ceiling**: a down-facing horizontal plane above camera 1 of at least `FLOOR_AREA_RATIO` × height².
* **wall**: a vertical plane whose extent along up is at least `WALL_EXTENT_RATIO` × the camera height (the
  floor's, else `twoview.floor.PRIOR.median_m`): cabinet fronts and table sides are lower.
* **other**: the rest (desks, table tops, shelves, slanted surfaces, small vertical faces).

`Gravity.floor_height_m` is set from the floor (camera 1's height above it along up), so that the z-up frame
(`room.frame.z_up_frame`) puts the floor at z = 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from plana3r_core.room.frame import Gravity
from plana3r_core.twoview.floor import PRIOR

HORIZONTAL_DEG = 10.0
VERTICAL_DEG = 10.0
FLOOR_AREA_RATIO = 0.3
WALL_EXTENT_RATIO = 0.6


@dataclass
class Orientation:
    """Per plane: its normal's cosine to up and camera 1's signed height above it (along up)."""

    cos_up: np.ndarray  # [M]
    height: np.ndarray  # [M] offset / (n·up): > 0 below camera 1 for up-facing planes (nan if vertical)


def _up(gravity: Gravity) -> np.ndarray:
    up = np.asarray(gravity.up, np.float64)
    return up / np.linalg.norm(up)


def _orientation(planes, up: np.ndarray) -> Orientation:
    n = np.array([p.normal for p in planes], np.float64).reshape(-1, 3)
    off = np.array([p.offset for p in planes], np.float64)
    c = n @ up
    with np.errstate(divide="ignore", invalid="ignore"):
        h = np.where(np.abs(c) > 1e-6, off / c, np.nan)
    return Orientation(c, h)


def find_floor(planes, gravity: Gravity):
    """The floor instance among `planes` (merge.PlaneInstance): the lowest large up-facing horizontal plane
    below camera 1 that some view shows (once the views are segmented, `pixel_counts`); None when none."""
    if not planes:
        return None
    o = _orientation(planes, _up(gravity))
    best, best_h = None, -np.inf
    for p, c, h in zip(planes, o.cos_up, o.height, strict=True):
        if c < np.cos(np.radians(HORIZONTAL_DEG)) or not h > 0 or p.area_m2 < FLOOR_AREA_RATIO * h * h:
            continue
        if p.pixel_counts and not any(p.pixel_counts.values()):  # segmented, and no view shows it
            continue
        if h > best_h:
            best, best_h = p, h
    return best


def assign_kinds(planes, gravity: Gravity | None) -> object | None:
    """Set `kind` on every plane (in place) and `gravity.floor_height_m` from the floor; returns the floor
    instance (None: no floor; every kind "other" when gravity is None or undecided)."""
    for p in planes:
        p.kind = "other"
    if gravity is None or gravity.source == "none" or not planes:
        return None
    up = _up(gravity)
    floor = find_floor(planes, gravity)
    o = _orientation(planes, up)
    cos_h, sin_v = np.cos(np.radians(HORIZONTAL_DEG)), np.sin(np.radians(VERTICAL_DEG))
    h_ref = PRIOR.median_m
    if floor is not None:
        floor.kind = "floor"
        h_ref = float(floor.offset / (np.asarray(floor.normal) @ up))
        gravity.floor_height_m = h_ref
    for p, c, h in zip(planes, o.cos_up, o.height, strict=True):
        if p is floor:
            continue
        if c <= -cos_h and h < 0 and p.area_m2 >= FLOOR_AREA_RATIO * h * h:  # down-facing, above camera 1
            p.kind = "ceiling"
        elif abs(c) <= sin_v and _extent_up(p, up) >= WALL_EXTENT_RATIO * h_ref:
            p.kind = "wall"
    return floor


def _extent_up(plane, up: np.ndarray) -> float:
    """The plane's extent along up (its boundary polygon's)."""
    b = np.asarray(plane.boundary, np.float64).reshape(-1, 3)
    if len(b) < 2:
        return 0.0
    s = b @ up
    return float(s.max() - s.min())
