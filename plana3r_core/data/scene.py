"""Procedural indoor scenes made of textured rectangles.

World frame: metres, z up, the floor at z = 0.  A scene is a flat array of rectangles (`SceneRects`), each
with a centre, two unit in-plane axes (u, v), half-extents along them, a plane-instance id (rectangles that
lie on the same geometric plane share it, e.g. the pieces of a wall around a door) and a material.

What a room holds: floor, ceiling and four walls; doors and windows as recesses in the walls (the wall is
split around the opening and the opening gets side faces and a back face); furniture as boxes (cabinets,
beds, sofas) and slabs (tables, shelves); slanted planes (a sloped ceiling panel, boards leaning on walls);
coplanar decals (posters, rugs) that share their support's plane id and only change the texture.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

# material pattern kinds (see textures.py)
PATTERN_PLAIN, PATTERN_STRIPES, PATTERN_CHECKER, PATTERN_TILES, PATTERN_WOOD, PATTERN_BLOTCH, PATTERN_DOTS = (
    range(7)
)
NUM_PATTERNS = 7
MATERIAL_DIM = 12  # pattern, scale, angle, noise_amp, noise_scale, noise_id, colour1 (3), colour2 (3)


# curved clutter surfaces (clutter.py makes them, raycast.py intersects them)
KIND_SPHERE, KIND_CYLINDER, KIND_CAP = 0, 1, 2


@dataclass(frozen=True)
class Clutter:
    """Q curved (or cap) surfaces.  World frame, metres."""

    kind: np.ndarray  # [Q] int64: KIND_SPHERE, KIND_CYLINDER (side), KIND_CAP (top disc)
    center: np.ndarray  # [Q, 3] sphere centre / cylinder base centre (the cap's cylinder's base)
    radius: np.ndarray  # [Q]
    height: np.ndarray  # [Q] cylinder height (0 for spheres)
    plane_id: np.ndarray  # [Q] int64: 0 (non-planar) or the cap's plane id
    material: np.ndarray  # [Q, MATERIAL_DIM]

    def __len__(self) -> int:
        return len(self.kind)


@dataclass(frozen=True)
class SceneConfig:
    """Ranges of the procedural generator (metres, degrees)."""

    room_size: tuple[float, float] = (3.0, 7.0)
    room_height: tuple[float, float] = (2.4, 3.2)
    furniture_count: tuple[int, int] = (2, 7)
    opening_prob: float = 0.6  # per wall
    slanted_prob: float = 0.5
    decal_count: tuple[int, int] = (3, 10)
    num_noise_textures: int = 8


@dataclass
class SceneRects:
    """R rectangles.  Arrays are float64 unless noted."""

    centers: np.ndarray  # [R, 3]
    axis_u: np.ndarray  # [R, 3] unit
    axis_v: np.ndarray  # [R, 3] unit, orthogonal to axis_u
    half: np.ndarray  # [R, 2] half-extents along u, v
    plane_id: np.ndarray  # [R] int64, >= 1
    material: np.ndarray  # [R, MATERIAL_DIM] float64
    layer: np.ndarray  # [R] int64: 0 = surface, 1 = decal drawn on top of a coplanar surface
    lights: np.ndarray  # [L, 4] point lights: position (3), intensity
    ambient: float
    noise: np.ndarray  # [N, S, S] float32 value-noise textures in [-1, 1]
    room: tuple[float, float, float]  # (Lx, Ly, Hc): the room spans [-Lx/2, Lx/2] x [-Ly/2, Ly/2] x [0, Hc]
    footprints: list[tuple[float, float, float, float]] = field(
        default_factory=list
    )  # obstacles (x0,y0,x1,y1)
    photo: np.ndarray | None = None  # [R, 4] real-photo texture (phototex.py), patch −1 = none
    clutter: Clutter | None = None  # curved objects (clutter.py); ray hits index them after the R rects
    # multiplies every metric length of the procedural textures (pattern period, noise size, the fine grain):
    # 1 = the sizes `material` draws (SyntheticConfig.texture_scale sets it)
    texture_scale: float = 1.0

    # Surfaces = the R rectangles, then the clutter's Q surfaces (the indices `raycast` returns).
    def surface_material(self) -> np.ndarray:
        """[R + Q, MATERIAL_DIM]"""
        return (
            self.material if self.clutter is None else np.concatenate([self.material, self.clutter.material])
        )

    def surface_plane_id(self) -> np.ndarray:
        """[R + Q] int64 (0 on non-planar clutter)"""
        return (
            self.plane_id if self.clutter is None else np.concatenate([self.plane_id, self.clutter.plane_id])
        )

    def surface_photo(self) -> np.ndarray | None:
        """[R + Q, 4] or None (clutter is never photo-textured)"""
        if self.photo is None or self.clutter is None:
            return self.photo
        none = np.zeros((len(self.clutter), self.photo.shape[1]))
        none[:, 0] = -1
        return np.concatenate([self.photo, none])

    def __len__(self) -> int:
        return self.centers.shape[0]

    @property
    def normals(self) -> np.ndarray:
        return np.cross(self.axis_u, self.axis_v)


class _Builder:
    def __init__(self, rng: np.random.Generator, cfg: SceneConfig) -> None:
        self.rng = rng
        self.cfg = cfg
        self.rows: list[
            tuple[np.ndarray, np.ndarray, np.ndarray, tuple[float, float], int, np.ndarray, int]
        ] = []
        self.next_plane = 1
        self.footprints: list[tuple[float, float, float, float]] = []

    def new_plane(self) -> int:
        pid = self.next_plane
        self.next_plane += 1
        return pid

    def add(
        self, center, u, v, hu: float, hv: float, plane: int, material: np.ndarray, layer: int = 0
    ) -> None:
        if hu <= 1e-3 or hv <= 1e-3:
            return
        u = np.asarray(u, float)
        v = np.asarray(v, float)
        u = u / np.linalg.norm(u)
        v = v - (v @ u) * u
        v = v / np.linalg.norm(v)
        self.rows.append((np.asarray(center, float), u, v, (hu, hv), plane, material, layer))

    # ---- materials -------------------------------------------------------------------------------------
    def colour(self, kind: str) -> np.ndarray:
        rng = self.rng
        if kind == "wall":
            base = rng.choice(
                [
                    [0.85, 0.83, 0.78],
                    [0.75, 0.8, 0.85],
                    [0.9, 0.85, 0.7],
                    [0.7, 0.75, 0.65],
                    [0.8, 0.7, 0.65],
                    [0.6, 0.65, 0.72],
                    [0.92, 0.92, 0.9],
                ]
            )
            return np.clip(base + rng.normal(0, 0.06, 3), 0.05, 1)
        if kind == "wood":
            base = np.array([0.55, 0.38, 0.22]) * rng.uniform(0.6, 1.4)
            return np.clip(base + rng.normal(0, 0.04, 3), 0.03, 1)
        return rng.uniform(0.05, 0.95, 3)

    def material(self, kind: str) -> np.ndarray:
        rng = self.rng
        if kind == "wall":
            pattern = rng.choice(
                [PATTERN_PLAIN, PATTERN_BLOTCH, PATTERN_STRIPES, PATTERN_DOTS], p=[0.15, 0.45, 0.25, 0.15]
            )
            c1 = self.colour("wall")
            c2 = np.clip(c1 * rng.uniform(0.7, 1.2) + rng.normal(0, 0.05, 3), 0, 1)
            scale = rng.uniform(0.1, 0.5)
        elif kind == "floor":
            pattern = rng.choice(
                [PATTERN_WOOD, PATTERN_TILES, PATTERN_CHECKER, PATTERN_BLOTCH], p=[0.4, 0.3, 0.1, 0.2]
            )
            c1 = self.colour("wood") if pattern == PATTERN_WOOD else self.colour("any")
            c2 = np.clip(c1 * rng.uniform(0.5, 0.9), 0, 1) if rng.random() < 0.7 else self.colour("any")
            scale = rng.uniform(0.15, 0.6)
        elif kind == "ceiling":
            pattern = rng.choice([PATTERN_PLAIN, PATTERN_TILES, PATTERN_BLOTCH], p=[0.4, 0.4, 0.2])
            c1 = np.clip(np.full(3, rng.uniform(0.75, 0.95)) + rng.normal(0, 0.03, 3), 0, 1)
            c2 = c1 * rng.uniform(0.75, 0.9)
            scale = rng.uniform(0.4, 0.8)
        elif kind == "wood":
            pattern = PATTERN_WOOD
            c1 = self.colour("wood")
            c2 = np.clip(c1 * rng.uniform(0.5, 0.8), 0, 1)
            scale = rng.uniform(0.05, 0.25)
        elif kind == "decal":
            pattern = rng.choice(
                [PATTERN_STRIPES, PATTERN_CHECKER, PATTERN_DOTS, PATTERN_BLOTCH, PATTERN_TILES]
            )
            c1 = self.colour("any")
            c2 = self.colour("any")
            scale = rng.uniform(0.03, 0.2)
        else:  # furniture / misc
            pattern = int(rng.integers(NUM_PATTERNS))
            c1 = self.colour("any")
            c2 = np.clip(c1 * rng.uniform(0.4, 1.3) + rng.normal(0, 0.1, 3), 0, 1)
            scale = rng.uniform(0.04, 0.4)
        angle = rng.choice([0.0, math.pi / 2]) if rng.random() < 0.7 else rng.uniform(0, math.pi)
        noise_amp = rng.uniform(0.08, 0.3)
        noise_scale = rng.uniform(0.05, 0.6)
        noise_id = rng.integers(self.cfg.num_noise_textures)
        return np.array([pattern, scale, angle, noise_amp, noise_scale, noise_id, *c1, *c2], float)

    # ---- composite shapes --------------------------------------------------------------------------------
    def box(
        self,
        center_xy,
        size,
        yaw: float,
        z0: float = 0.0,
        material: np.ndarray | None = None,
        open_front: bool = False,
        top_material: np.ndarray | None = None,
    ) -> None:
        """Axis box of size (sx, sy, sz) standing on z0, rotated by yaw; 5 faces (no bottom)."""
        sx, sy, sz = size
        mat = self.material("furniture") if material is None else material
        c, s = math.cos(yaw), math.sin(yaw)
        ex = np.array([c, s, 0.0])
        ey = np.array([-s, c, 0.0])
        ez = np.array([0.0, 0.0, 1.0])
        ctr = np.array([center_xy[0], center_xy[1], z0 + sz / 2])
        self.add(
            ctr + ez * sz / 2,
            ex,
            ey,
            sx / 2,
            sy / 2,
            self.new_plane(),
            mat if top_material is None else top_material,
        )
        for sign in (1, -1):
            self.add(ctr + sign * ex * sx / 2, ey, ez, sy / 2, sz / 2, self.new_plane(), mat)
            if not (open_front and sign == -1):
                self.add(ctr + sign * ey * sy / 2, ex, ez, sx / 2, sz / 2, self.new_plane(), mat)
        corners = [ctr[:2] + a * ex[:2] * sx / 2 + b * ey[:2] * sy / 2 for a in (-1, 1) for b in (-1, 1)]
        xs = [p[0] for p in corners]
        ys = [p[1] for p in corners]
        self.footprints.append((min(xs), min(ys), max(xs), max(ys)))

    def slab(self, center, size, yaw: float, material: np.ndarray) -> None:
        """A thin box (table top, shelf board) with all 6 faces; no footprint."""
        sx, sy, sz = size
        c, s = math.cos(yaw), math.sin(yaw)
        ex = np.array([c, s, 0.0])
        ey = np.array([-s, c, 0.0])
        ez = np.array([0.0, 0.0, 1.0])
        ctr = np.asarray(center, float)
        for sign in (1, -1):
            self.add(ctr + sign * ez * sz / 2, ex, ey, sx / 2, sy / 2, self.new_plane(), material)
            self.add(ctr + sign * ex * sx / 2, ey, ez, sy / 2, sz / 2, self.new_plane(), material)
            self.add(ctr + sign * ey * sy / 2, ex, ez, sx / 2, sz / 2, self.new_plane(), material)


def _wall_frames(Lx: float, Ly: float) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """Per wall: (centre at z=0, in-plane horizontal axis, wall length); the inward normal is z × axis."""
    return [
        (np.array([0.0, -Ly / 2, 0.0]), np.array([1.0, 0.0, 0.0]), Lx),
        (np.array([Lx / 2, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]), Ly),
        (np.array([0.0, Ly / 2, 0.0]), np.array([-1.0, 0.0, 0.0]), Lx),
        (np.array([-Lx / 2, 0.0, 0.0]), np.array([0.0, -1.0, 0.0]), Ly),
    ]


def _add_wall(
    b: _Builder, base: np.ndarray, ax: np.ndarray, length: float, Hc: float, mat: np.ndarray, plane: int
) -> list[tuple[float, float, float, float]]:
    """One wall, maybe with a door or window recess.  Returns free (a0, a1, z0, z1) spans for decals."""
    rng = b.rng
    ez = np.array([0.0, 0.0, 1.0])
    inward = np.cross(ez, ax)
    if rng.random() >= b.cfg.opening_prob or length < 2.0:
        b.add(base + ez * Hc / 2, ax, ez, length / 2, Hc / 2, plane, mat)
        return [(-length / 2, length / 2, 0.0, Hc)]
    door = rng.random() < 0.5
    w = rng.uniform(0.8, 1.0) if door else rng.uniform(0.7, min(1.8, length - 1.0))
    z0 = 0.0 if door else rng.uniform(0.7, 1.0)
    z1 = min(rng.uniform(2.0, 2.15), Hc - 0.15) if door else min(z0 + rng.uniform(0.7, 1.3), Hc - 0.2)
    a_c = rng.uniform(-length / 2 + w / 2 + 0.3, length / 2 - w / 2 - 0.3)
    a0, a1 = a_c - w / 2, a_c + w / 2
    depth = rng.uniform(0.08, 0.35)
    # wall pieces around the opening (same plane)
    left = a0 + length / 2
    right = length / 2 - a1
    b.add(base + ax * (-length / 2 + left / 2) + ez * Hc / 2, ax, ez, left / 2, Hc / 2, plane, mat)
    b.add(base + ax * (a1 + right / 2) + ez * Hc / 2, ax, ez, right / 2, Hc / 2, plane, mat)
    b.add(base + ax * a_c + ez * (z1 + Hc) / 2, ax, ez, w / 2, (Hc - z1) / 2, plane, mat)
    if z0 > 0:
        b.add(base + ax * a_c + ez * z0 / 2, ax, ez, w / 2, z0 / 2, plane, mat)
    # recess: back face, two sides, top and bottom
    back_mat = b.material("wood" if door else "furniture")
    if not door:  # windows: bright, low-texture "glass"
        back_mat[6:9] = np.clip(np.array([0.75, 0.85, 0.95]) + rng.normal(0, 0.05, 3), 0, 1)
        back_mat[9:12] = back_mat[6:9] * 0.9
    side_mat = mat.copy()
    back = base - inward * depth
    b.add(back + ax * a_c + ez * (z0 + z1) / 2, ax, ez, w / 2, (z1 - z0) / 2, b.new_plane(), back_mat)
    for a in (a0, a1):
        b.add(
            base - inward * depth / 2 + ax * a + ez * (z0 + z1) / 2,
            inward,
            ez,
            depth / 2,
            (z1 - z0) / 2,
            b.new_plane(),
            side_mat,
        )
    b.add(
        base - inward * depth / 2 + ax * a_c + ez * z1, ax, inward, w / 2, depth / 2, b.new_plane(), side_mat
    )
    b.add(
        base - inward * depth / 2 + ax * a_c + ez * z0,
        ax,
        inward,
        w / 2,
        depth / 2,
        1 if door else b.new_plane(),
        side_mat if not door else b.material("floor"),
    )
    spans = [(-length / 2, a0 - 0.05, 0.0, Hc), (a1 + 0.05, length / 2, 0.0, Hc)]
    return [s for s in spans if s[1] - s[0] > 0.3]


def _free_spot(b: _Builder, half_x: float, half_y: float, Lx: float, Ly: float, tries: int = 30):
    for _ in range(tries):
        x = b.rng.uniform(-Lx / 2 + half_x, Lx / 2 - half_x)
        y = b.rng.uniform(-Ly / 2 + half_y, Ly / 2 - half_y)
        box = (x - half_x - 0.1, y - half_y - 0.1, x + half_x + 0.1, y + half_y + 0.1)
        if all(box[2] < f[0] or box[0] > f[2] or box[3] < f[1] or box[1] > f[3] for f in b.footprints):
            return x, y
    return None


def _add_furniture(b: _Builder, Lx: float, Ly: float, Hc: float) -> None:
    rng = b.rng
    n = int(rng.integers(b.cfg.furniture_count[0], b.cfg.furniture_count[1] + 1))
    for _ in range(n):
        kind = rng.choice(
            ["cabinet", "table", "shelf", "bed", "sofa", "box"], p=[0.25, 0.2, 0.15, 0.1, 0.15, 0.15]
        )
        yaw = rng.choice([0.0, math.pi / 2]) if rng.random() < 0.75 else rng.uniform(0, math.pi)
        if kind == "cabinet":
            size = (rng.uniform(0.4, 1.6), rng.uniform(0.35, 0.6), rng.uniform(0.5, 2.0))
        elif kind == "table":
            size = (rng.uniform(0.7, 1.8), rng.uniform(0.6, 1.0), rng.uniform(0.7, 0.78))
        elif kind == "shelf":
            size = (rng.uniform(0.6, 1.2), rng.uniform(0.25, 0.4), rng.uniform(1.2, 2.0))
        elif kind == "bed":
            size = (rng.uniform(1.9, 2.1), rng.uniform(0.9, 1.6), rng.uniform(0.4, 0.6))
        elif kind == "sofa":
            size = (rng.uniform(1.4, 2.2), rng.uniform(0.8, 0.95), rng.uniform(0.4, 0.5))
        else:
            size = (rng.uniform(0.3, 0.7), rng.uniform(0.3, 0.7), rng.uniform(0.2, 0.6))
        size = (min(size[0], Lx - 0.8), min(size[1], Ly - 0.8), min(size[2], Hc - 0.3))
        r = 0.5 * math.hypot(size[0], size[1])
        spot = _free_spot(b, r, r, Lx, Ly)
        if spot is None:
            continue
        x, y = spot
        if kind == "table":
            mat = b.material("wood")
            top = 0.03
            b.slab((x, y, size[2] - top / 2), (size[0], size[1], top), yaw, mat)
            c, s = math.cos(yaw), math.sin(yaw)
            leg_mat = b.material("furniture")
            for sx in (-1, 1):  # two panel legs
                off = sx * (size[0] / 2 - 0.04)
                b.slab(
                    (x + c * off, y + s * off, (size[2] - top) / 2),
                    (0.04, size[1] * 0.9, size[2] - top),
                    yaw,
                    leg_mat,
                )
            half = 0.5 * math.hypot(size[0], size[1])
            b.footprints.append((x - half, y - half, x + half, y + half))
        elif kind == "shelf":
            mat = b.material("wood")
            b.box((x, y), size, yaw, material=mat, open_front=True)
            c, s = math.cos(yaw), math.sin(yaw)
            for k in range(1, int(rng.integers(2, 5))):
                z = size[2] * k / 4.5
                # boards sit inside the box, slightly recessed from the open front
                b.slab((x + s * 0.02, y - c * 0.02, z), (size[0] - 0.02, size[1] - 0.04, 0.02), yaw, mat)
        elif kind == "sofa":
            mat = b.material("furniture")
            b.box((x, y), size, yaw, material=mat)
            c, s = math.cos(yaw), math.sin(yaw)
            back_d = 0.2
            off = size[1] / 2 - back_d / 2
            b.slab((x - s * off, y + c * off, size[2] + 0.2), (size[0], back_d, 0.4), yaw, mat)
        else:
            b.box((x, y), size, yaw, top_material=b.material("wood") if rng.random() < 0.4 else None)


def _add_slanted(b: _Builder, Lx: float, Ly: float, Hc: float) -> None:
    rng = b.rng
    ez = np.array([0.0, 0.0, 1.0])
    walls = _wall_frames(Lx, Ly)
    if rng.random() < 0.5:  # sloped ceiling panel along one wall
        base, ax, length = walls[int(rng.integers(4))]
        inward = np.cross(ez, ax)
        run = rng.uniform(0.6, 1.5)
        drop = rng.uniform(0.4, 0.9)
        p_wall = base + ez * (Hc - drop)
        p_ceil = base + inward * run + ez * Hc
        ctr = (p_wall + p_ceil) / 2 - inward * 1e-3
        down = p_wall - p_ceil
        b.add(
            ctr, ax, down, length / 2 - 1e-3, np.linalg.norm(down) / 2, b.new_plane(), b.material("ceiling")
        )
    for _ in range(int(rng.integers(0, 3))):  # boards leaning on a wall
        base, ax, length = walls[int(rng.integers(4))]
        inward = np.cross(ez, ax)
        h = rng.uniform(0.8, 1.8)
        tilt = math.radians(rng.uniform(10, 35))
        w = rng.uniform(0.4, 1.2)
        a = rng.uniform(-length / 2 + w, length / 2 - w)
        foot = base + ax * a + inward * (h * math.sin(tilt) + 0.01)
        top = base + ax * a + ez * (h * math.cos(tilt)) + inward * 0.01
        b.add((foot + top) / 2, ax, top - foot, w / 2, h / 2, b.new_plane(), b.material("furniture"))


def generate_scene(rng: np.random.Generator, cfg: SceneConfig | None = None) -> SceneRects:
    """A random furnished room; deterministic for a given generator state."""
    cfg = cfg or SceneConfig()
    b = _Builder(rng, cfg)
    Lx = rng.uniform(*cfg.room_size)
    Ly = rng.uniform(*cfg.room_size)
    Hc = rng.uniform(*cfg.room_height)
    ex, ey, ez = np.eye(3)
    floor_plane = b.new_plane()  # = 1; door recess floors share it
    floor_mat = b.material("floor")
    b.add([0, 0, 0], ex, ey, Lx / 2, Ly / 2, floor_plane, floor_mat)
    b.add([0, 0, Hc], ex, ey, Lx / 2, Ly / 2, b.new_plane(), b.material("ceiling"))
    wall_mat = b.material("wall")
    spans_per_wall = []
    for base, ax, length in _wall_frames(Lx, Ly):
        mat = wall_mat if rng.random() < 0.7 else b.material("wall")
        plane = b.new_plane()
        spans_per_wall.append((base, ax, plane, _add_wall(b, base, ax, length, Hc, mat, plane)))
    _add_furniture(b, Lx, Ly, Hc)
    if rng.random() < cfg.slanted_prob:
        _add_slanted(b, Lx, Ly, Hc)
    # decals: posters on walls, rugs on the floor (coplanar, drawn on top, same plane id)
    for _ in range(int(rng.integers(cfg.decal_count[0], cfg.decal_count[1] + 1))):
        if rng.random() < 0.7:
            base, ax, plane, spans = spans_per_wall[int(rng.integers(4))]
            if not spans:
                continue
            a0, a1, _, _ = spans[int(rng.integers(len(spans)))]
            w = min(rng.uniform(0.3, 1.2), (a1 - a0) * 0.9)
            h = rng.uniform(0.3, 1.0)
            a = rng.uniform(a0 + w / 2, a1 - w / 2)
            z = rng.uniform(1.0 + h / 2, max(1.0 + h / 2, Hc - 0.2 - h / 2))
            b.add(base + ax * a + ez * z, ax, ez, w / 2, h / 2, plane, b.material("decal"), layer=1)
        else:
            w, h = rng.uniform(0.8, 2.5), rng.uniform(0.6, 2.0)
            x = rng.uniform(-Lx / 2 + w / 2, Lx / 2 - w / 2) if Lx > w else 0.0
            y = rng.uniform(-Ly / 2 + h / 2, Ly / 2 - h / 2) if Ly > h else 0.0
            b.add([x, y, 0.0], ex, ey, w / 2, h / 2, floor_plane, b.material("decal"), layer=1)
    nl = int(rng.integers(1, 4))
    lights = np.stack(
        [
            [
                rng.uniform(-Lx / 3, Lx / 3),
                rng.uniform(-Ly / 3, Ly / 3),
                Hc - rng.uniform(0.1, 0.5),
                rng.uniform(2, 6) / nl,
            ]
            for _ in range(nl)
        ]
    )
    noise = rng.uniform(-1, 1, (cfg.num_noise_textures, 32, 32)).astype(np.float32)
    rows = b.rows
    return SceneRects(
        centers=np.stack([r[0] for r in rows]),
        axis_u=np.stack([r[1] for r in rows]),
        axis_v=np.stack([r[2] for r in rows]),
        half=np.array([r[3] for r in rows], float),
        plane_id=np.array([r[4] for r in rows], np.int64),
        material=np.stack([r[5] for r in rows]),
        layer=np.array([r[6] for r in rows], np.int64),
        lights=lights,
        ambient=float(rng.uniform(0.25, 0.5)),
        noise=noise,
        room=(Lx, Ly, Hc),
        footprints=list(b.footprints),
    )
