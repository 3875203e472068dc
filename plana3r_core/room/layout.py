"""The room measured: plane dimensions and the floor plan (walls, corners, the floor seen, the cameras).

    dims = plane_dimensions(recon)          # {plane id: PlaneDimensions}, in the gravity frame
    plan = room_layout(recon)               # Layout: one plan of the whole (bundle-adjusted) scene

Everything is in the z-up gravity frame of `recon.gravity` (room.frame: `T_world_from_1`, metres).  Without
a gravity (the room stage did not run) the camera is taken as held upright (`Gravity.upright`), and the
layout says so in its warning.  The plan uses the planes' kinds (`PlaneInstance.kind`, set by the room
stage): floor instances give the floor, wall instances the walls; nothing here guesses a kind.

The floor plan, on the floor plane (x, y of the gravity frame):
1. Floor: each floor instance (within `FLOOR_SAME_M` of the largest one's height) has its boundary polygon
   projected to (x, y); their union is rasterised at
   `FLOOR_RASTER_M` and traced back into polygons (`floor_polygons`); its area is the floor seen.
2. Walls: each wall instance's horizontal normal h and line h·p = c on the floor plane (c: the area-weighted
   median of its member primitives' centres along h, so a recess's back face joined to it does not move it);
   the instances of one physical wall (a wall split by a door or a cabinet in front of it) are one wall when
   their lines lie within `WALL_SAME_DEG` and `WALL_SAME_M`.  A wall's seen extent is the span of its
   boundary points along the line, its height the span of their z.
3. Corners: two walls whose lines cross at more than `CORNER_MIN_DEG` meet at the crossing when it lies
   within `CORNER_GAP_M` of an end of each wall's seen extent (the measured gap, the larger of the two, is
   kept in the corner); each wall end takes its nearest such corner, and both walls must agree.  The walls'
   ends move to their corners: a wall with a corner at both ends is seen end to end (`closed`), and its
   length is the distance between them.  Angles are never forced: two walls at 100° meet at 100°.
4. The longest cycle of walls closed at both ends, through their corners, is the room outline
   (`enclosed`, `enclosed_area_m2`); walls off it (a door recess's faces) stay in the plan as walls.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from plana3r_core.reconstruction import Reconstruction
from plana3r_core.room.frame import Gravity

WALL_MAX_TILT_DEG = 30.0  # a wall's normal within this of horizontal (else it has no line on the floor)
HORIZONTAL_DEG = 30.0  # a plane whose normal is within this of up is horizontal (width x depth, no height)
WALL_SAME_DEG = 10.0  # two wall instances on one wall: horizontal normals within this
WALL_SAME_M = 0.15  # ... and lines within this (metres, along the normal)
CORNER_MIN_DEG = 30.0  # walls whose lines cross at less than this never make a corner
CORNER_GAP_M = 0.6  # a corner lies within this of a seen end of both walls
FLOOR_SAME_M = 0.15  # floor instances within this of the largest one's height are the floor (a sill is not)
FLOOR_RASTER_M = 0.01  # cell of the floor union's raster
FLOOR_RASTER_MAX = 4000  # at most this many cells along the floor's long side
HINT_SOURCES = ("baseline", "known_distance", "poses")


def scale_confidence(recon: Reconstruction) -> tuple[str, str]:
    """(confidence, scale_source): 'hint' when a user's metric fact set the scale, else 'network' (a length
    at the network's scale is only as good as that scale: tens of percent on real photos)."""
    sc = recon.scale
    source = getattr(sc, "source", None) or "network"
    if source == "network" and recon.floor_scale is not None and recon.floor_scale.get("factor", 1.0) != 1.0:
        source = "network+floor"
    return ("hint" if source in HINT_SOURCES else "network"), source


def gravity_of(recon: Reconstruction) -> Gravity:
    """The scene's gravity, or the upright fall-back (with its reason) when the room stage did not run."""
    if recon.gravity is not None:
        return recon.gravity
    return Gravity.upright(
        "no gravity estimated (the room stage did not run): the camera is taken as upright"
    )


def _to_world(T: np.ndarray, X: np.ndarray) -> np.ndarray:
    return np.asarray(X, np.float64).reshape(-1, 3) @ T[:3, :3].T + T[:3, 3]


@dataclass
class PlaneDimensions:
    """One plane's size in the gravity frame (metres)."""

    width_m: float  # horizontal extent: along a wall; a horizontal plane's long side
    height_m: float  # vertical extent (about 0 for a horizontal plane)
    depth_m: float | None  # a horizontal plane's short side (None for the others)
    area_m2: float
    kind: str
    orientation: str  # horizontal | vertical | slanted


def _min_rect_sides(xy: np.ndarray) -> tuple[float, float]:
    if len(xy) < 3:
        ext = np.ptp(xy, axis=0) if len(xy) else np.zeros(2)
        return float(ext.max()), float(ext.min())
    (_, _), (w, h), _ = cv2.minAreaRect(xy.astype(np.float32))
    return float(max(w, h)), float(min(w, h))


def plane_dimensions(recon: Reconstruction) -> dict[int, PlaneDimensions]:
    """Width, height (and a horizontal plane's depth), area and kind of every plane, in the gravity frame."""
    T = gravity_of(recon).T_world_from_1
    out = {}
    for p in recon.planes:
        B = _to_world(T, p.boundary)
        n = T[:3, :3] @ np.asarray(p.normal, np.float64)
        tilt = float(np.degrees(np.arccos(np.clip(abs(n[2]), 0.0, 1.0))))  # angle of the normal to up
        height = float(np.ptp(B[:, 2])) if len(B) else 0.0
        if tilt <= HORIZONTAL_DEG:
            w, d = _min_rect_sides(B[:, :2])
            out[p.id] = PlaneDimensions(w, height, d, float(p.area_m2), p.kind, "horizontal")
            continue
        h = n[:2] / max(np.linalg.norm(n[:2]), 1e-12)
        along = np.array([-h[1], h[0]])
        width = float(np.ptp(B[:, :2] @ along)) if len(B) else 0.0
        orient = "vertical" if tilt >= 90.0 - WALL_MAX_TILT_DEG / 3 else "slanted"
        out[p.id] = PlaneDimensions(width, height, None, float(p.area_m2), p.kind, orient)
    return out


@dataclass
class Wall:
    """One wall on the floor plane: a segment from `start` to `end` (x, y metres, gravity frame)."""

    id: int  # 1..W
    plane_ids: list[int]  # the plane instances on it (largest first)
    start: np.ndarray  # [2]
    end: np.ndarray  # [2]
    normal: np.ndarray  # [2] unit, horizontal normal of the wall (facing the cameras)
    height_m: float  # vertical extent seen
    seen: tuple[float, float]  # the seen extent along the wall (metres, from its line's foot point)
    corners: list[int | None] = field(default_factory=lambda: [None, None])  # corner id at start / end

    @property
    def length_m(self) -> float:
        return float(np.linalg.norm(self.end - self.start))

    @property
    def closed(self) -> bool:
        """A corner at both ends: the wall is seen end to end and its length is the wall's."""
        return self.corners[0] is not None and self.corners[1] is not None


@dataclass
class Corner:
    id: int  # 1..C
    point: np.ndarray  # [2]
    walls: tuple[int, int]
    angle_deg: float  # between the two walls, measured inside the corner (90 in a box room)
    gap_m: float  # the measured gap: how far the corner lies beyond or inside the walls' seen ends


@dataclass
class CameraPlace:
    view: int  # 0-based
    position: np.ndarray  # [3] gravity frame
    heading_deg: float  # viewing direction on the floor plane, from +x towards +y
    height_above_floor_m: float | None


@dataclass
class Layout:
    """The floor plan of one scene (gravity frame, metres)."""

    floor_polygons: list[np.ndarray]  # [k, 2] each, counter-clockwise
    floor_seen_m2: float  # the floor seen: the union of the floor instances (inside the outline, if any)
    floor_z: float | None  # the floor's height in the gravity frame (None: no floor)
    floor_plane_ids: list[int]
    walls: list[Wall]
    corners: list[Corner]
    cameras: list[CameraPlace]
    enclosed: np.ndarray | None  # [k, 2] the room outline when the walls close into one loop
    T_world_from_1: np.ndarray
    gravity_source: str
    confidence: str  # hint | network (scale_confidence)
    scale_source: str
    warnings: list[str] = field(default_factory=list)

    @property
    def enclosed_area_m2(self) -> float | None:
        return None if self.enclosed is None else abs(_shoelace(self.enclosed))

    @property
    def floor_area_m2(self) -> float:
        """The room's floor area: inside its outline when the walls close, else the floor seen."""
        area = self.enclosed_area_m2
        return self.floor_seen_m2 if area is None else area

    @property
    def warning(self) -> str | None:
        return "; ".join(self.warnings) if self.warnings else None

    @property
    def empty(self) -> bool:
        return not self.walls and not self.floor_polygons


def _shoelace(P: np.ndarray) -> float:
    x, y = P[:, 0], P[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def _floor(
    recon: Reconstruction, T: np.ndarray, clip: np.ndarray | None = None
) -> tuple[list[np.ndarray], float, float | None, list[int]]:
    """(polygons, area seen, floor z, plane ids) of the floor instances' union (clipped to `clip`, [k, 2])."""
    floors = [p for p in recon.planes if p.kind == "floor" and len(p.boundary) >= 3]
    if not floors:
        return [], 0.0, None, []
    pts = [_to_world(T, p.boundary) for p in floors]
    main_z = float(np.median(pts[int(np.argmax([p.area_m2 for p in floors]))][:, 2]))
    keep = [k for k, B in enumerate(pts) if abs(float(np.median(B[:, 2])) - main_z) <= FLOOR_SAME_M]
    floors, pts = [floors[k] for k in keep], [pts[k] for k in keep]
    w = np.concatenate([np.full(len(B), p.area_m2 / len(B)) for p, B in zip(floors, pts, strict=True)])
    allp = np.concatenate(pts)
    floor_z = float(np.average(allp[:, 2], weights=w))
    lo, hi = allp[:, :2].min(0), allp[:, :2].max(0)
    res = max(FLOOR_RASTER_M, float((hi - lo).max()) / FLOOR_RASTER_MAX)
    shape = (np.ceil((hi - lo) / res).astype(int) + 3)[::-1]
    mask = np.zeros(shape, np.uint8)
    for B in pts:
        cells = np.round((B[:, :2] - lo) / res + 1).astype(np.int32)
        cv2.fillPoly(mask, [cells], 1)
    if clip is not None:
        inside = np.zeros_like(mask)
        cv2.fillPoly(inside, [np.round((clip - lo) / res + 1).astype(np.int32)], 1)
        mask &= inside
    area = float(mask.sum()) * res * res
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    polys = []
    for c in contours:
        c = cv2.approxPolyDP(c, 1.0, True)[:, 0, :].astype(np.float64)
        if len(c) < 3:
            continue
        P = (c - 1) * res + lo
        if _shoelace(P) < 0:
            P = P[::-1]
        polys.append(P)
    polys.sort(key=lambda P: -abs(_shoelace(P)))
    return polys, area, floor_z, [p.id for p in floors]


@dataclass
class _WallLine:
    h: np.ndarray  # [2] unit normal
    c: float  # h·p = c
    weight: float
    plane_ids: list[int]
    points: list[np.ndarray]  # world boundary points of its instances
    offsets: list[float] = field(default_factory=list)  # each instance's own line offset along h
    areas: list[float] = field(default_factory=list)

    def add(self, h: np.ndarray, B: np.ndarray, area: float, plane_id: int, offset: float) -> None:
        hh = self.h * self.weight + h * area
        self.h = hh / np.linalg.norm(hh)
        self.weight += area
        self.points.append(B)
        self.plane_ids.append(plane_id)
        self.areas.append(area)
        self.offsets.append(offset)
        self.c = _weighted_median(np.asarray(self.offsets), np.asarray(self.areas))


def _weighted_median(x: np.ndarray, w: np.ndarray) -> float:
    order = np.argsort(x)
    cum = np.cumsum(w[order])
    return float(x[order[min(int(np.searchsorted(cum, cum[-1] / 2)), len(x) - 1)]])


def _instance_offset(recon: Reconstruction, p, T: np.ndarray, h: np.ndarray, B: np.ndarray) -> float:
    """Where a wall instance's line lies along h: the area-weighted median of its member primitives' centres
    (a window recess's back face the merge joined to the wall does not pull the line off it, as the
    instance's refit plane and its boundary do), else the median of its boundary."""
    prims = recon.primitives
    if prims is None or not len(p.members) or len(prims) <= int(np.max(p.members)):
        return float(np.median(B[:, :2] @ h))
    idx = np.asarray(p.members)
    C = _to_world(T, prims.centers[idx].detach().cpu().numpy())
    r = prims.radii[idx].detach().cpu().numpy().astype(np.float64)
    return _weighted_median(C[:, :2] @ h, np.maximum(4 * r[:, 0] * r[:, 1], 1e-12))


def _wall_lines(recon: Reconstruction, T: np.ndarray) -> list[_WallLine]:
    sin_tilt = np.sin(np.radians(WALL_MAX_TILT_DEG))
    cos_same = np.cos(np.radians(WALL_SAME_DEG))
    lines: list[_WallLine] = []
    for p in sorted(recon.planes, key=lambda p: -p.area_m2):
        if p.kind != "wall" or len(p.boundary) < 2:
            continue
        n = T[:3, :3] @ np.asarray(p.normal, np.float64)
        if abs(n[2]) > sin_tilt:
            continue
        B = _to_world(T, p.boundary)
        h = n[:2] / np.linalg.norm(n[:2])
        off = _instance_offset(recon, p, T, h, B)
        for ln in lines:
            if float(ln.h @ h) > cos_same and abs(off - ln.c) < WALL_SAME_M:
                ln.add(h, B, p.area_m2, p.id, off)
                break
        else:
            ln = _WallLine(h, 0.0, 0.0, [], [])
            ln.add(h, B, p.area_m2, p.id, off)
            lines.append(ln)
    return lines


def _walls(lines: list[_WallLine]) -> list[Wall]:
    walls = []
    for k, ln in enumerate(lines, start=1):
        allp = np.concatenate(ln.points)
        along = np.array([-ln.h[1], ln.h[0]])
        s = allp[:, :2] @ along
        foot = ln.h * ln.c
        s0, s1 = float(s.min()), float(s.max())
        walls.append(
            Wall(id=k, plane_ids=list(ln.plane_ids), start=foot + s0 * along, end=foot + s1 * along,
                 normal=ln.h.copy(), height_m=float(np.ptp(allp[:, 2])), seen=(s0, s1))
        )  # fmt: skip
    return walls


def _corners(walls: list[Wall]) -> list[Corner]:
    """Corners where two walls' lines cross near an end of each (see the module docstring, step 3)."""
    cos_min = np.cos(np.radians(CORNER_MIN_DEG))
    cands = []  # (gap, a, end_a, b, end_b, point)
    for ia, a in enumerate(walls):
        for ib in range(ia + 1, len(walls)):
            b = walls[ib]
            if abs(float(a.normal @ b.normal)) > cos_min:
                continue
            X = np.linalg.solve(np.stack([a.normal, b.normal]), [a.normal @ a.start, b.normal @ b.start])
            ends = []
            for w in (a, b):
                along = np.array([-w.normal[1], w.normal[0]])
                s = float((X - w.normal * float(w.normal @ w.start)) @ along)
                e = int(abs(s - w.seen[1]) < abs(s - w.seen[0]))
                ends.append((e, abs(s - w.seen[e])))
            gap = max(ends[0][1], ends[1][1])
            if gap <= CORNER_GAP_M:
                cands.append((gap, ia, ends[0][0], ib, ends[1][0], X))
    cands.sort(key=lambda c: c[0])
    taken: set[tuple[int, int]] = set()
    corners = []
    for gap, ia, ea, ib, eb, X in cands:  # nearest first: each wall end takes its nearest corner
        if (ia, ea) in taken or (ib, eb) in taken:
            continue
        taken |= {(ia, ea), (ib, eb)}
        cid = len(corners) + 1
        for i, e in ((ia, ea), (ib, eb)):
            w = walls[i]
            if e == 0:
                w.start = X.copy()
            else:
                w.end = X.copy()
            w.corners[e] = cid
        corners.append(Corner(cid, X.copy(), (walls[ia].id, walls[ib].id), 0.0, float(gap)))
    for c in corners:  # the angle inside the corner, from each wall's other end (after every end moved)
        u = []
        for wid in c.walls:
            w = walls[wid - 1]
            far = w.end if w.corners[0] == c.id else w.start
            d = far - c.point
            u.append(d / max(np.linalg.norm(d), 1e-12))
        c.angle_deg = float(np.degrees(np.arccos(np.clip(u[0] @ u[1], -1.0, 1.0))))
    return corners


def _loop(walls: list[Wall], corners: list[Corner]) -> np.ndarray | None:
    """The room outline: the corners in order along the longest cycle of closed walls through corners
    (walls off the cycle, e.g. a door recess's faces, are left out), else None."""
    wall_of = {w.id: w for w in walls}
    best = None
    for start in sorted((w for w in walls if w.closed), key=lambda w: -w.length_m):
        order, wall, cid, seen = [], start, start.corners[1], {start.id}
        while True:
            order.append(cid)
            other = next(x for x in corners[cid - 1].walls if x != wall.id)
            wall = wall_of[other]
            if wall.id == start.id or not wall.closed or wall.id in seen:
                break
            seen.add(wall.id)
            cid = wall.corners[1] if wall.corners[0] == cid else wall.corners[0]
        if wall.id == start.id and len(order) >= 3 and (best is None or len(order) > len(best)):
            best = order
    if best is None:
        return None
    P = np.stack([corners[c - 1].point for c in best])
    return P if _shoelace(P) > 0 else P[::-1]


def _cameras(recon: Reconstruction, T: np.ndarray, floor_z: float | None) -> list[CameraPlace]:
    out = []
    for v in recon.views:
        Tk = T @ np.asarray(v.T_1_from_k, np.float64)
        c, fwd = Tk[:3, 3], Tk[:3, 2]
        heading = float(np.degrees(np.arctan2(fwd[1], fwd[0])))
        hf = None if floor_z is None else float(c[2] - floor_z)
        out.append(CameraPlace(v.index, c.copy(), heading, hf))
    return out


def room_layout(recon: Reconstruction) -> Layout:
    """The floor plan of `recon` (after the plane stage; the room stage's gravity and kinds where it ran)."""
    grav = gravity_of(recon)
    T = grav.T_world_from_1
    confidence, source = scale_confidence(recon)
    warnings = []
    if recon.gravity is None:
        warnings.append(grav.reason)
    elif grav.source == "none":
        warnings.append(f"gravity not found ({grav.reason}): the camera is taken as upright")
    if len(recon.views) < 2 or (len(recon.views) == 2 and np.allclose(recon.views[1].T_1_from_k, np.eye(4))):
        warnings.append("one image: the plan holds only what one view sees, at the network's scale")
    if confidence == "network":
        warnings.append("the lengths are at the network's scale (no baseline, distance or pose hint)")
    walls = _walls(_wall_lines(recon, T))
    corners = _corners(walls)
    enclosed = _loop(walls, corners)
    polys, area, floor_z, floor_ids = _floor(recon, T, enclosed)
    if not recon.planes:
        warnings.append("no planes were found")
    elif not any(p.kind != "other" for p in recon.planes):
        why = " (the room stage did not run)" if recon.gravity is None else ""
        warnings.append(f"no plane is labelled floor, wall or ceiling{why}")
    if not polys:
        warnings.append("no floor plane: the floor polygon and its area are empty")
    if not walls:
        warnings.append("no wall planes: the plan has no walls")
    return Layout(
        floor_polygons=polys, floor_seen_m2=area, floor_z=floor_z, floor_plane_ids=floor_ids, walls=walls,
        corners=corners, cameras=_cameras(recon, T, floor_z), enclosed=enclosed, T_world_from_1=T,
        gravity_source=grav.source, confidence=confidence, scale_source=source, warnings=warnings,
    )  # fmt: skip
