"""Non-planar clutter for the synthetic rooms (issue 17: "add non-planar clutter").

Real rooms hold things that are not planes: bins, pots, lamps, balls, bottles.  The rooms of `scene.py` are
made of rectangles only, so the network never sees a curved surface in training.  This module adds, on the
floor away from the furniture, spheres and upright capped cylinders; `raycast.py` intersects them exactly:

* sphere: centre c, radius r (resting on the floor: c_z = r); non-planar (plane id 0);
* cylinder side: base centre b on the floor, radius r, height h, axis +z; non-planar (plane id 0);
* cylinder cap: the disc at height h, a plane of its own (a new plane id): a real plane the network may
  represent with a primitive.

`add_tabletop` puts smaller ones (fruit, mugs, bottles) on the furniture tops, for close-up views of desks and
tables (`cameras.sample_close`).

Ground truth stays exact (depth, normals, plane ids).  Each object gets a procedural material (the
`scene._Builder` generator), textured in its own surface coordinates (around × up, metres).  Clutter is drawn
from its own generator (`generate_pair` seeds it from the pair seed), so rooms without clutter are exactly the
rooms of before; its footprints are added to the room's so that cameras are not placed inside it.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from plana3r_core.data.scene import (
    KIND_CAP,
    KIND_CYLINDER,
    KIND_SPHERE,
    Clutter,
    SceneConfig,
    SceneRects,
    _Builder,
)

SPHERE_RADIUS = (0.08, 0.35)
CYLINDER_RADIUS = (0.05, 0.3)
CYLINDER_HEIGHT = (0.15, 1.1)
SPHERE_PROB = 0.4
WALL_GAP = 0.05  # metres between an object and a wall / furniture footprint


def add_clutter(scene: SceneRects, rng: np.random.Generator, count: tuple[int, int]) -> SceneRects:
    """`scene` with 0..count[1] objects (at least count[0] tried) on its floor; see the module doc."""
    n = int(rng.integers(count[0], count[1] + 1))
    if n <= 0:
        return scene
    Lx, Ly, _ = scene.room
    b = _Builder(rng, SceneConfig())
    footprints = list(scene.footprints)
    next_plane = int(scene.plane_id.max()) + 1
    rows: list[tuple[int, np.ndarray, float, float, int, np.ndarray]] = []
    for _ in range(n):
        sphere = rng.random() < SPHERE_PROB
        r = rng.uniform(*(SPHERE_RADIUS if sphere else CYLINDER_RADIUS))
        h = 0.0 if sphere else rng.uniform(*CYLINDER_HEIGHT)
        spot = _free_spot(rng, footprints, r + WALL_GAP, Lx, Ly)
        if spot is None:
            continue
        x, y = spot
        footprints.append((x - r, y - r, x + r, y + r))
        mat = b.material("furniture")
        if sphere:
            rows.append((KIND_SPHERE, np.array([x, y, r]), r, 0.0, 0, mat))
        else:
            base = np.array([x, y, 0.0])
            rows.append((KIND_CYLINDER, base, r, h, 0, mat))
            rows.append((KIND_CAP, base, r, h, next_plane, b.material("furniture")))
            next_plane += 1
    if not rows:
        return scene
    return dataclasses.replace(scene, clutter=_merge(scene.clutter, _clutter(rows)), footprints=footprints)


TOP_Z = (0.3, 1.3)  # heights of the furniture tops that take table-top objects (tables, cabinets, beds...)
TOP_MIN_HALF = 0.2  # both half-extents of such a top at least this (shelf boards are too shallow)
TABLETOP_SPHERE_RADIUS = (0.03, 0.1)  # fruit, balls
TABLETOP_CYLINDER_RADIUS = (0.025, 0.1)  # mugs, bottles, pots, tins
TABLETOP_CYLINDER_HEIGHT = (0.06, 0.35)


def furniture_tops(scene: SceneRects) -> list[int]:
    """Indices of the upward-facing furniture tops: horizontal rectangles at TOP_Z, both half-extents at
    least TOP_MIN_HALF. A slab's bottom face shares its top's axes, so of two tops over the same spot only
    the upper one is kept."""
    n = scene.normals
    cand = [
        i
        for i in range(len(scene))
        if abs(n[i, 2]) > 0.99
        and TOP_Z[0] <= scene.centers[i, 2] <= TOP_Z[1]
        and scene.half[i].min() >= TOP_MIN_HALF
        and scene.layer[i] == 0
    ]
    keep = []
    for i in cand:
        covered = any(
            j != i
            and np.linalg.norm(scene.centers[j, :2] - scene.centers[i, :2]) < 0.05
            and 0 < scene.centers[j, 2] - scene.centers[i, 2] < 0.1
            for j in cand
        )
        if not covered:
            keep.append(i)
    return keep


def add_tabletop(scene: SceneRects, rng: np.random.Generator, count: tuple[int, int]) -> SceneRects:
    """`scene` with count[0]..count[1] small objects (spheres, capped cylinders) standing on its furniture
    tops (`furniture_tops`): the things on desks and tables that close-up photos show; added to the
    clutter."""
    tops = furniture_tops(scene)
    n = int(rng.integers(count[0], count[1] + 1))
    if n <= 0 or not tops:
        return scene
    b = _Builder(rng, SceneConfig())
    next_plane = int(scene.plane_id.max()) + 1
    if scene.clutter is not None and len(scene.clutter):
        next_plane = max(next_plane, int(scene.clutter.plane_id.max()) + 1)
    placed: list[tuple[np.ndarray, float]] = []  # (base, radius) of the objects put down here
    rows: list[tuple[int, np.ndarray, float, float, int, np.ndarray]] = []
    for _ in range(n):
        i = tops[int(rng.integers(len(tops)))]
        sphere = rng.random() < SPHERE_PROB
        r = rng.uniform(*(TABLETOP_SPHERE_RADIUS if sphere else TABLETOP_CYLINDER_RADIUS))
        hu, hv = scene.half[i] - r - WALL_GAP
        if hu <= 0 or hv <= 0:
            continue
        base = (
            scene.centers[i] + rng.uniform(-hu, hu) * scene.axis_u[i] + rng.uniform(-hv, hv) * scene.axis_v[i]
        )
        if any(np.linalg.norm(base[:2] - c[:2]) < r + rc + 0.02 for c, rc in placed):
            continue
        placed.append((base, r))
        if sphere:
            rows.append((KIND_SPHERE, base + [0.0, 0.0, r], r, 0.0, 0, b.material("furniture")))
        else:
            h = rng.uniform(*TABLETOP_CYLINDER_HEIGHT)
            rows.append((KIND_CYLINDER, base, r, h, 0, b.material("furniture")))
            rows.append((KIND_CAP, base, r, h, next_plane, b.material("furniture")))
            next_plane += 1
    if not rows:
        return scene
    return dataclasses.replace(scene, clutter=_merge(scene.clutter, _clutter(rows)))


def _clutter(rows) -> Clutter:
    return Clutter(
        kind=np.array([r[0] for r in rows], np.int64),
        center=np.stack([r[1] for r in rows]).astype(float),
        radius=np.array([r[2] for r in rows], float),
        height=np.array([r[3] for r in rows], float),
        plane_id=np.array([r[4] for r in rows], np.int64),
        material=np.stack([r[5] for r in rows]),
    )


def _merge(a: Clutter | None, b: Clutter) -> Clutter:
    if a is None or not len(a):
        return b
    return Clutter(
        *(np.concatenate([getattr(a, f.name), getattr(b, f.name)]) for f in dataclasses.fields(Clutter))
    )


def _free_spot(rng: np.random.Generator, footprints, half: float, Lx: float, Ly: float, tries: int = 30):
    if Lx / 2 - half <= -Lx / 2 + half or Ly / 2 - half <= -Ly / 2 + half:
        return None
    for _ in range(tries):
        x = rng.uniform(-Lx / 2 + half, Lx / 2 - half)
        y = rng.uniform(-Ly / 2 + half, Ly / 2 - half)
        if all(x + half < f[0] or x - half > f[2] or y + half < f[1] or y - half > f[3] for f in footprints):
            return x, y
    return None
