"""Merge planar primitives (rectangles) into plane instances.

Two passes over a symmetric graph, so the result is a function of the *set* of primitives, not of their
order (the published greedy merge is order-dependent):

1. Coarse pass.  Candidate neighbours come from a KD-tree on the centres (bounding-sphere test).  Two
   primitives i, j are linked when they are spatially adjacent (the two rectangles, grown by
   `ADJACENCY_GAP_M` in-plane and `distance_m` along the normals, overlap: a separating-axis test),
   their normals differ by less than `normal_angle_deg` (signed: normals face the camera that predicted
   them, so the two sides of a thin wall stay apart), and each centre lies within
   `distance_m` of the other's plane.  Connected components of that graph are the coarse groups.
   Against chaining (a slowly curving surface linking up), each group's plane is refit and the members
   further than `distance_m` / `normal_angle_deg` from it are split off; the graph is then cut along the
   split and its components taken again (one deterministic round).
2. Fine pass.  Groups are nodes; two groups are linked when some pair of their members is adjacent, their
   refit normals differ by less than `fine_normal_angle_deg`, and the area-weighted mean distance of one
   group's centres to the other's plane is below `fine_distance_m` (either direction).  Components again.

Each instance's plane is refit with area weights: n = normalise(sum a_i n_i), offset from the weighted
centroid.  Plane convention: n·X + offset = 0 in view 1's camera frame (OpenCV, metres); with the normal
facing the cameras, offset > 0 is the distance of camera 1 from the plane.  Instances whose union area (the
member rectangles rasterised in the plane at <= 1 cm) is below `min_area_m2` are dropped (id 0).

Instance ids are 1..M, by decreasing area; ties by the smallest member key (view, level, cell row, cell
col).  Colours come from `plana3r_core.planes.palette`, keyed by id.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import cv2
import numpy as np
import torch
from scipy.spatial import cKDTree

from plana3r_core.geometry import rotmat_to_quat
from plana3r_core.options import MergeOptions
from plana3r_core.planes import palette
from plana3r_core.primitives import Primitives

log = logging.getLogger(__name__)

ADJACENCY_GAP_M = 0.05  # in-plane slack of the adjacency test (the published "dev" merge uses 0.05 m)
_RASTER_MAX_PX = 512  # union-area raster: at most this many cells along an instance's long side
_RASTER_MIN_RES_M = 0.01
_GRID_MARGIN = 1.5  # cell coordinate of an instance's lowest (u, v): its outline stays off cell centres
_RASTER_CHUNK = 1 << 21  # grid cells per batch of groups in the union rasterisation
_RASTER_SPANS = 1 << 19  # row spans per batch of members (~12 temporaries of 8 bytes each per span)
_PAIR_CHUNK = 1 << 18  # candidate pairs per adjacency-test batch
MAX_CANDIDATE_PAIRS = 20_000_000  # beyond this the merge refuses (memory ~ 1 GB) instead of thrashing

# Corners of a rectangle in units of its radii, counter-clockwise seen from the normal side.
_CORNERS = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], dtype=np.float64)


@dataclass
class PlaneInstance:
    """One merged plane (frame: view 1's OpenCV camera frame, metres)."""

    id: int  # 1..M
    normal: np.ndarray  # [3] unit, n·X + offset = 0
    offset: float  # metres
    area_m2: float  # area of the union of the member rectangles
    colour: tuple[int, int, int]  # palette colour of the id (RGB 0..255)
    members: np.ndarray  # [m] int64 indices into the primitive set
    boundary: np.ndarray  # [B, 3] outer boundary polygon of the union (largest part), in the plane
    centroid: np.ndarray  # [3] area-weighted centroid of the member centres, projected on the plane
    pixel_counts: dict[int, int] = field(default_factory=dict)  # view index -> labelled pixels
    floor: bool = False  # the floor found in the photos (`floor_members`)
    kind: str = "other"  # room.frame.PlaneKind: floor | ceiling | wall | other (the room stage)

    def distance(self, X: np.ndarray) -> np.ndarray:
        """Signed distances of points [..., 3] to the plane."""
        return X @ self.normal + self.offset


@dataclass
class MergeResult:
    planes: list[PlaneInstance]
    primitive_plane: np.ndarray  # [P] int64 instance id per primitive (0 = none)
    flattened: Primitives  # the primitives snapped onto their instance planes (unassigned ones unchanged)
    plane_params: np.ndarray  # [P, 4] (n, offset) per primitive: its instance plane, or its own plane


@dataclass
class _Rows32:
    """The pair tests' float32 structure of arrays: every field is a view of one contiguous [15, P] array,
    so a component (e.g. `n[2]`, the normals' z) is a contiguous 1-D array over the primitives and a pair
    gather `n[2][i]` is one fast take."""

    ax: np.ndarray  # [3, P] local x axes (components x, y, z)
    ay: np.ndarray  # [3, P] local y axes
    n: np.ndarray  # [3, P] normals
    c: np.ndarray  # [3, P] centres
    r: np.ndarray  # [2, P] radii (x, y)
    d: np.ndarray  # [P] own plane offsets

    @staticmethod
    def of(C: np.ndarray, R: np.ndarray, r: np.ndarray, d: np.ndarray) -> _Rows32:
        rows = np.concatenate([R[:, :, 0].T, R[:, :, 1].T, R[:, :, 2].T, C.T, r.T, d[None]])
        rows = rows.astype(np.float32)
        return _Rows32(ax=rows[0:3], ay=rows[3:6], n=rows[6:9], c=rows[9:12], r=rows[12:14], d=rows[14])


def _take(rows: np.ndarray, idx: np.ndarray) -> list[np.ndarray]:
    """Per component row, the entries of `idx`: [k, P] rows -> k arrays [E]."""
    return [row[idx] for row in rows]


def _dot3(x: list[np.ndarray], y: list[np.ndarray]) -> np.ndarray:
    return x[0] * y[0] + x[1] * y[1] + x[2] * y[2]


@dataclass
class _Geometry:
    C: np.ndarray  # [P, 3]
    R: np.ndarray  # [P, 3, 3]
    N: np.ndarray  # [P, 3]
    r: np.ndarray  # [P, 2]
    d: np.ndarray  # [P] own offsets
    area: np.ndarray  # [P]
    keys: np.ndarray  # [P, 4] (view, level, row, col)
    f32: _Rows32  # the same geometry as float32 rows (pair tests)


def as_float64(t: torch.Tensor) -> np.ndarray:
    """A tensor as a float64 numpy array (converted in numpy: torch's own .double() on a few thousand
    rotation matrices starts its thread pool and costs milliseconds of CPU on a loaded machine)."""
    a = t.detach().cpu()
    if a.dtype in (torch.float32, torch.float64):
        return a.numpy().astype(np.float64)
    return a.double().numpy()


def _geometry(prims: Primitives) -> _Geometry:
    C = as_float64(prims.centers)
    R = as_float64(prims.rotations)
    r = as_float64(prims.radii).clip(min=0)
    N = R[:, :, 2]
    keys = np.concatenate(
        [prims.view.cpu().numpy()[:, None], prims.level.cpu().numpy()[:, None], prims.cell.cpu().numpy()], 1
    ).astype(np.int64)
    N = np.ascontiguousarray(N)
    d = -(N * C).sum(1)
    area = 4 * r[:, 0] * r[:, 1]
    return _Geometry(C=C, R=R, N=N, r=r, d=d, area=area, keys=keys, f32=_Rows32.of(C, R, r, d))


def _candidate_pairs(g: _Geometry, gap: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pairs (i [E], j [E]), i < j, whose bounding spheres (grown by gap) overlap, and their squared centre
    distances [E] (float32, from the float32 centres the pair tests use).

    Primitives are bucketed by bounding radius (powers of two) and each pair of buckets is queried with
    its own search radius, so a few large rectangles do not inflate the search among many small ones.
    """
    P = len(g.C)
    if P < 2:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.float32)
    rho = np.linalg.norm(g.r, axis=1)
    cls = np.floor(np.log2(np.maximum(rho, 1e-3))).astype(np.int64)
    buckets = [np.flatnonzero(cls == c) for c in np.unique(cls)]
    # sliding-midpoint splits on uncompacted nodes: ~30% faster here than the default median tree
    trees = [cKDTree(g.C[idx], balanced_tree=False, compact_nodes=False) for idx in buckets]
    rmax = [float(rho[idx].max()) for idx in buckets]
    # guard against scenes whose rectangles all overlap (e.g. an untrained model's huge primitives): count
    # before materialising when a bucket pair could exceed the budget, and fail with a clear error
    total = 0
    for a in range(len(buckets)):
        for b in range(a, len(buckets)):
            na, nb = len(buckets[a]), len(buckets[b])
            worst = na * (na - 1) // 2 if a == b else na * nb
            if worst <= MAX_CANDIDATE_PAIRS // 4:
                continue
            n = int(trees[a].count_neighbors(trees[b], rmax[a] + rmax[b] + gap))
            total += (n - na) // 2 if a == b else n
    if total > MAX_CANDIDATE_PAIRS:
        raise ValueError(
            f"{P} primitives overlap too much to merge ({total} candidate pairs > {MAX_CANDIDATE_PAIRS}); "
            "the primitives are implausibly large"
        )
    first, second = [], []  # 1-D index arrays throughout: row selections of [E, 2] arrays are slow
    for a, (ia, ta) in enumerate(zip(buckets, trees, strict=True)):
        pa = ta.query_pairs(2 * rmax[a] + gap, output_type="ndarray")
        first.append(ia[pa[:, 0]])  # ia is increasing and pa[:, 0] < pa[:, 1]: already i < j
        second.append(ia[pa[:, 1]])
        for b in range(a + 1, len(buckets)):
            m = ta.sparse_distance_matrix(trees[b], rmax[a] + rmax[b] + gap, output_type="ndarray")
            e0, e1 = ia[m["i"]], buckets[b][m["j"]]
            first.append(np.minimum(e0, e1))
            second.append(np.maximum(e0, e1))
    i = np.concatenate(first).astype(np.int64, copy=False)
    j = np.concatenate(second).astype(np.int64, copy=False)
    delta = [ci - cj for ci, cj in zip(_take(g.f32.c, i), _take(g.f32.c, j), strict=True)]
    reach = (rho[i] + rho[j] + gap).astype(np.float32)
    d2 = _dot3(delta, delta)
    keep = (d2 <= reach * reach) & (i != j)
    return i[keep], j[keep], d2[keep]


def _touches(g: _Geometry, a: np.ndarray, b: np.ndarray, gap: float, off_plane: float) -> np.ndarray:
    """Whether rectangles a and b (grown by gap in-plane) overlap, and lie within off_plane of each other.

    Separating-axis test on the four in-plane axes of the two rectangles (exact for coplanar ones) plus
    the two normals (with off_plane slack).
    """
    # structure-of-arrays, float32: every operand below is a contiguous 1-D array over the pairs
    S = g.f32
    A = [_take(axis, a) for axis in (S.ax, S.ay, S.n)]  # a's axes x, y, n (components)
    B = [_take(axis, b) for axis in (S.ax, S.ay, S.n)]
    d = [ca - cb for ca, cb in zip(_take(S.c, a), _take(S.c, b), strict=True)]
    ra, rb = _take(S.r, a), _take(S.r, b)

    # |B_k · A_l| (the normal-normal entry is not needed)
    M = [[np.abs(_dot3(B[k], A[l])) if k < 2 or l < 2 else None for l in range(3)] for k in range(3)]
    ok = np.ones(len(a), bool)
    for k in range(3):
        # along b's axis k: a's extent + b's (its radius, or off_plane along the normal)
        ext = M[k][0] * ra[0] + M[k][1] * ra[1] + (rb[k] + gap if k < 2 else np.float32(off_plane))
        ok &= np.abs(_dot3(d, B[k])) <= ext
        # along a's axis k
        ext = M[0][k] * rb[0] + M[1][k] * rb[1] + (ra[k] + gap if k < 2 else np.float32(off_plane))
        ok &= np.abs(_dot3(d, A[k])) <= ext
    return ok


def _adjacent(
    g: _Geometry, i: np.ndarray, j: np.ndarray, ncos: np.ndarray, d2: np.ndarray, gap: float, off_plane: float
) -> np.ndarray:  # fmt: skip
    """`_touches` for every pair, skipping the full test where the centres are provably close enough.

    Each of the separating-axis conditions bounds |d·axis| <= ‖d‖ from above by an extent that is at least
    r_min(b) + gap + |n_a·n_b|·r_min(a) along b's in-plane axes (b's axis projects onto a's plane with
    length >= |n_a·n_b|, and |A_x·B_k| + |A_y·B_k| >= that length), the same with a and b swapped along
    a's, and off_plane along the normals.  Pairs whose centre distance is below 99% of the smallest of
    these bounds pass every condition (the 1% margin is far above the float32 rounding of both sides), so
    the result is exactly that of `_touches` on all pairs; on the bench scene ~60% of the pairs skip it.
    """
    rmin = np.minimum(g.f32.r[0], g.f32.r[1])
    ra, rb = rmin[i], rmin[j]
    c = np.abs(ncos)
    bound = np.minimum(np.minimum(rb + c * ra, ra + c * rb) + np.float32(gap), np.float32(off_plane))
    bound *= np.float32(0.99)
    adj = d2 <= bound * bound
    rest = np.flatnonzero(~adj)
    for s0 in range(0, len(rest), _PAIR_CHUNK):  # bounded temporaries on very large scenes
        k = rest[s0 : s0 + _PAIR_CHUNK]
        adj[k] = _touches(g, i[k], j[k], gap, off_plane if np.isscalar(off_plane) else off_plane[k])
    return adj


def _components(n: int, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Connected components of the undirected graph with edges (a[k], b[k]): per node, the smallest node
    index of its component.

    Union-find in numpy rounds: every edge whose two ends still carry different labels hooks the larger
    label (a root) onto the smaller one (np.minimum.at), then labels are shortcut to their roots until
    every node points at one; edges inside a component drop out (every round, also the first: skipping
    the filter when no edge drops saved ~0.5 ms per job at 6k primitives, not worth a second path).
    Several times faster than building scipy's sparse graph for ~100k edges; the result is a function of
    the edge set alone.
    """
    lab = np.arange(n)
    while len(a):
        la, lb = lab[a], lab[b]
        cross = la != lb
        a, b, la, lb = a[cross], b[cross], la[cross], lb[cross]
        if not len(a):
            break
        np.minimum.at(lab, np.maximum(la, lb), np.minimum(la, lb))
        while True:  # shortcut: after this loop lab[x] is a root (lab[lab[x]] == lab[x])
            nxt = lab[lab]
            if np.array_equal(nxt, lab):
                break
            lab = nxt
    return lab


def _refit(g: _Geometry, labels: np.ndarray, n_groups: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Area-weighted plane per group: normals [G, 3], offsets [G], centroids [G, 3]."""
    w = np.maximum(g.area, 1e-12)
    wsum = np.bincount(labels, w, n_groups)
    n = np.stack([np.bincount(labels, w * g.N[:, k], n_groups) for k in range(3)], 1)
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    n = np.where(norm > 1e-9, n / np.maximum(norm, 1e-12), np.array([0.0, 0.0, -1.0]))
    cen = np.stack([np.bincount(labels, w * g.C[:, k], n_groups) for k in range(3)], 1) / wsum[:, None]
    return n, -(n * cen).sum(1), cen


def _relabel(labels: np.ndarray) -> tuple[np.ndarray, int]:
    uniq, inv = np.unique(labels, return_inverse=True)
    return inv.astype(np.int64), len(uniq)


FLOOR_DEPTH_REL = 0.10  # floor merge: |camera-1 ray depth of the centre / the floor's along that ray - 1|
FLOOR_NORMAL_DEG = 15.0  # floor merge: normal within this of the floor's
FLOOR_GROUP_SHARE = 0.5  # floor merge: a merged group joins the floor when this share of its area is on it


def floor_members(prims: Primitives, normal: np.ndarray, height: float) -> np.ndarray:
    """[P] bool: the primitives (frame 0) that lie on the floor n·X + height = 0 (n up, camera-1 frame).

    A primitive is on the floor when its normal is within FLOOR_NORMAL_DEG of the floor's and its centre's
    depth along the ray from camera 1 is within FLOOR_DEPTH_REL of the floor's depth along that ray (a depth
    tolerance, relative as the depth errors are)."""
    g = _geometry(prims)
    n = np.asarray(normal, np.float64)
    nc = g.C @ n  # < 0 below camera 1
    t = np.where(nc < -1e-9, -height / np.minimum(nc, -1e-9), np.inf)  # floor hit = t * centre
    near = np.abs(1.0 / t - 1.0) <= FLOOR_DEPTH_REL
    return near & (g.N @ n >= np.cos(np.radians(FLOOR_NORMAL_DEG)))


def merge_primitives(
    prims: Primitives, options: MergeOptions | None = None, floor: np.ndarray | None = None
) -> MergeResult:
    """Merge primitives (any frame; typically frame 0) into plane instances.  See the module docstring.

    floor: [P] bool, the primitives on the floor (`floor_members`): after both passes, every group with at
    least FLOOR_GROUP_SHARE of its area on the floor (a lone primitive on the floor included) joins one group,
    whose instance is marked `floor`."""
    opt = options or MergeOptions()
    g = _geometry(prims)
    if len(g.C) == 0:
        return MergeResult([], np.zeros(0, np.int64), prims, np.zeros((0, 4)))
    if not (np.isfinite(g.C).all() and np.isfinite(g.R).all() and np.isfinite(g.r).all()):
        raise ValueError("primitives contain non-finite centres, rotations or radii")
    cos1 = np.cos(np.deg2rad(opt.normal_angle_deg))
    cos2 = np.cos(np.deg2rad(opt.fine_normal_angle_deg))
    coarse = _Tolerance(g, opt.distance_m, opt.distance_rel)
    i, j, ncos = _adjacent_pairs(g, min(cos1, cos2), coarse)
    labels, G = _coarse_groups(g, i, j, ncos, cos1, coarse)
    fine = _Tolerance(g, opt.fine_distance_m, opt.fine_distance_rel)
    labels, G = _fine_groups(g, i, j, labels, G, cos2, fine)
    if floor is not None and floor.any():  # groups mostly on the floor (by area) and floor singletons join it
        on = np.bincount(labels, g.area * floor, G) / np.maximum(np.bincount(labels, g.area, G), 1e-12)
        joins = on[labels] >= FLOOR_GROUP_SHARE
        labels, G = _relabel(np.where(joins, G, labels))
        floor = joins
    out = _finish(prims, g, labels, G, opt)
    if floor is not None and floor.any():
        ids = np.unique(out.primitive_plane[floor])
        for p in out.planes:
            p.floor = bool(ids.size == 1 and p.id == ids[0] and ids[0] > 0)
    return out


class _Tolerance:
    """A merge distance threshold: `abs_m`, or, with `rel` > 0, max(abs_m, rel x the distance of the centres
    from camera 1) (depth errors grow with depth).  Per primitive, per pair (mean of the two ranges) and per
    pair of groups (mean of the groups' area-weighted mean ranges)."""

    def __init__(self, g: _Geometry, abs_m: float, rel: float = 0.0) -> None:
        self.abs_m, self.rel = float(abs_m), float(rel)
        self.range = np.linalg.norm(g.C, axis=1) if self.rel > 0 else None
        self.w = g.area

    def of(self, idx: np.ndarray) -> np.ndarray | float:
        return self.abs_m if self.range is None else np.maximum(self.abs_m, self.rel * self.range[idx])

    def pair(self, i: np.ndarray, j: np.ndarray) -> np.ndarray | float:
        if self.range is None:
            return self.abs_m
        r = 0.5 * (self.range[i] + self.range[j])
        return np.maximum(self.abs_m, self.rel * r).astype(np.float32)

    def groups(self, labels: np.ndarray, G: int, s: np.ndarray, t: np.ndarray) -> np.ndarray | float:
        if self.range is None:
            return self.abs_m
        w = np.maximum(self.w, 1e-12)
        mean = np.bincount(labels, w * self.range, G) / np.maximum(np.bincount(labels, w, G), 1e-12)
        return np.maximum(self.abs_m, self.rel * 0.5 * (mean[s] + mean[t]))


def _adjacent_pairs(
    g: _Geometry, min_cos: float, tol: _Tolerance
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The adjacent pairs (i, j) with normal cosines above `min_cos` (shared by both passes), and the
    cosines."""
    i, j, d2 = _candidate_pairs(g, ADJACENCY_GAP_M)
    ncos = _dot3(_take(g.f32.n, i), _take(g.f32.n, j))
    keep = ncos > min_cos
    i, j, ncos, d2 = i[keep], j[keep], ncos[keep], d2[keep]
    adj = _adjacent(g, i, j, ncos, d2, ADJACENCY_GAP_M, tol.pair(i, j))
    return i[adj], j[adj], ncos[adj]


def _coarse_groups(
    g: _Geometry, i: np.ndarray, j: np.ndarray, ncos: np.ndarray, cos1: float, tol: _Tolerance
) -> tuple[np.ndarray, int]:
    """Coarse pass: components of the adjacent pairs with close normals and each centre near the other's
    plane, then the anti-chaining split (members far from their group's refit plane leave it)."""
    S, P = g.f32, len(g.C)
    ni, nj = _take(S.n, i), _take(S.n, j)
    ci, cj = _take(S.c, i), _take(S.c, j)
    pd = np.maximum(np.abs(_dot3(nj, ci) + S.d[j]), np.abs(_dot3(ni, cj) + S.d[i]))
    linked = (ncos > cos1) & (pd < tol.pair(i, j))
    ca, cb = i[linked], j[linked]
    labels, G = _relabel(_components(P, ca, cb))

    n_g, d_g, _ = _refit(g, labels, G)
    dist = np.abs((n_g[labels] * g.C).sum(1) + d_g[labels])
    outlier = ((g.N * n_g[labels]).sum(1) <= cos1) | (dist >= tol.of(np.arange(P)))
    if outlier.any():
        keep = (labels[ca] == labels[cb]) & (outlier[ca] == outlier[cb])
        ca, cb = ca[keep], cb[keep]
        labels, G = _relabel(_components(P, ca, cb))
    return labels, G


def _fine_groups(
    g: _Geometry,
    i: np.ndarray,
    j: np.ndarray,
    labels: np.ndarray,
    G: int,
    cos2: float,
    tol: _Tolerance,
) -> tuple[np.ndarray, int]:
    """Fine pass: groups linked by an adjacent member pair, close refit normals and a small area-weighted
    mean distance of one group's centres to the other's plane (either direction) are joined."""
    n_g, d_g, _ = _refit(g, labels, G)
    la, lb = labels[i], labels[j]
    cross = la != lb
    ga, gb = np.minimum(la[cross], lb[cross]), np.maximum(la[cross], lb[cross])
    code = np.unique(ga * G + gb)
    gpairs = np.stack(np.divmod(code, G), 1)
    if not len(gpairs):
        return labels, G
    s, t = gpairs[:, 0], gpairs[:, 1]
    ok = (n_g[s] * n_g[t]).sum(1) > cos2
    dist_st = np.full(len(gpairs), np.inf)
    dist_ts = np.full(len(gpairs), np.inf)
    if ok.any():
        mean_dist = _MeanDistance(g, labels, G, n_g, d_g)
        dist_st[ok] = mean_dist(s[ok], t[ok])
        dist_ts[ok] = mean_dist(t[ok], s[ok])
    fine = ok & (np.minimum(dist_st, dist_ts) < tol.groups(labels, G, s, t))
    glabels = _components(G, s[fine], t[fine])
    return _relabel(glabels[labels])


class _MeanDistance:
    """Area-weighted mean |distance| of group src's member centres to group dst's plane, for pairs of
    groups (src [K], dst [K]) -> [K]."""

    def __init__(self, g: _Geometry, labels: np.ndarray, G: int, n_g: np.ndarray, d_g: np.ndarray) -> None:
        self.g, self.n_g, self.d_g = g, n_g, d_g
        self.w = np.maximum(g.area, 1e-12)
        self.wsum = np.bincount(labels, self.w, G)
        self.order = np.argsort(labels, kind="stable")
        self.starts = np.searchsorted(labels[self.order], np.arange(G + 1))
        self.sizes = np.diff(self.starts)

    def __call__(self, src: np.ndarray, dst: np.ndarray) -> np.ndarray:
        cnt = self.sizes[src]
        pair = np.repeat(np.arange(len(src)), cnt)
        offs = np.arange(cnt.sum()) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        m = self.order[self.starts[src][pair] + offs]
        t_ = dst[pair]
        vals = self.w[m] * np.abs((self.g.C[m] * self.n_g[t_]).sum(1) + self.d_g[t_])
        return np.bincount(pair, vals, len(src)) / self.wsum[src]


def _plane_bases(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """In-plane orthonormal bases (u, v) [G, 3] each of unit normals n [G, 3] (u = n × e_k, v = n × u)."""
    a = np.eye(3)[np.argmin(np.abs(n), axis=1)]
    u = np.cross(n, a)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    return u, np.cross(n, u)


@dataclass
class _Grids:
    """The member rectangles of every group rasterised in its plane: one flat coverage buffer of all grids.

    Group k's grid is `shape[k]` = (rows, cols) cells of `res[k]` metres starting at `base[k]`; cell
    (row, col) is centred at uv = lo[k] + (col, row)·res[k] - _GRID_MARGIN·res[k] in the basis (u[k], v[k])
    around cen[k].
    """

    covered: list[np.ndarray]  # per chunk: flat bool coverage of the chunk's grids
    chunk: np.ndarray  # [G] chunk of each group
    base: np.ndarray  # [G] offset of each group's grid in its chunk's buffer
    shape: np.ndarray  # [G, 2] rows, cols
    res: np.ndarray  # [G]
    lo: np.ndarray  # [G, 2]
    u: np.ndarray  # [G, 3]
    v: np.ndarray  # [G, 3]
    cen: np.ndarray  # [G, 3]
    area: np.ndarray  # [G] m²

    def mask(self, k: int) -> np.ndarray:
        rows, cols = self.shape[k]
        flat = self.covered[self.chunk[k]][self.base[k] : self.base[k] + rows * cols]
        return flat.view(np.uint8).reshape(rows, cols)


def _rasterise_groups(
    g: _Geometry, labels: np.ndarray, G: int, R_flat: np.ndarray, C_flat: np.ndarray, n: np.ndarray,
    cen: np.ndarray,
) -> _Grids:  # fmt: skip
    """Rasterise every group's (flattened) member rectangles in its plane, all groups in one go.

    A cell belongs to the union when its centre lies inside some member rectangle (closed).  Each
    rectangle is cut into one span of cells per grid row it covers (the row's chord through the
    rectangle, from its two in-plane axes); the spans of all rectangles of all groups go into one
    difference buffer (+1 at the first cell, -1 after the last), whose running sum is the coverage count.
    Spans never leave their row, so one flat cumulative sum serves every grid.  Groups are processed in
    chunks of bounded buffer size, and their members' spans in batches of bounded count.
    """
    u, v = _plane_bases(n)
    ul, vl = u[labels], v[labels]
    # member axes (unit, in the plane) in the (u, v) basis, and centres
    ax = np.stack([(R_flat[:, :, 0] * ul).sum(1), (R_flat[:, :, 0] * vl).sum(1)], 1)  # [P, 2]
    ay = np.stack([(R_flat[:, :, 1] * ul).sum(1), (R_flat[:, :, 1] * vl).sum(1)], 1)
    d = C_flat - cen[labels]
    c_uv = np.stack([(d * ul).sum(1), (d * vl).sum(1)], 1)
    r = g.r
    ext = np.abs(ax) * r[:, :1] + np.abs(ay) * r[:, 1:]  # [P, 2] half extents along u, v
    order = np.argsort(labels, kind="stable")
    starts = np.searchsorted(labels[order], np.arange(G))
    lo = np.minimum.reduceat((c_uv - ext)[order], starts)
    hi = np.maximum.reduceat((c_uv + ext)[order], starts)
    res = np.maximum(_RASTER_MIN_RES_M, (hi - lo).max(1) / _RASTER_MAX_PX)
    # cell coordinates run from _GRID_MARGIN to extent + _GRID_MARGIN: at least one empty cell each side
    shape = (np.ceil((hi - lo) / res[:, None]).astype(np.int64) + 3)[:, ::-1]  # rows, cols
    cells_of = _member_cells(g.r, labels, c_uv, ax, ay, ext, lo, res)
    covered, chunk, base, area = _coverage(labels, G, shape, res, cells_of)
    return _Grids(covered, chunk, base, shape, res, lo, u, v, cen, area)


@dataclass
class _MemberCells:
    """Each member rectangle in cell units of its group's grid (cell centres at integers)."""

    gc: np.ndarray  # [P, 2] centre (x = column, y = row)
    row0: np.ndarray  # [P] first grid row it covers
    nrows: np.ndarray  # [P] rows it covers: one span each
    axes: list  # per in-plane axis: (flat, slope, half, a_v, rad), see `_member_cells`


def _member_cells(
    r: np.ndarray, labels: np.ndarray, c_uv: np.ndarray, ax: np.ndarray, ay: np.ndarray, ext: np.ndarray,
    lo: np.ndarray, res: np.ndarray,
) -> _MemberCells:  # fmt: skip
    """Member centres, rows and row-chord parameters in cell units of the member's group grid."""
    rs = res[labels]
    gc = (c_uv - lo[labels]) / rs[:, None] + _GRID_MARGIN
    ey = ext[:, 1] / rs
    row0 = np.ceil(gc[:, 1] - ey).astype(np.int64)
    nrows = np.maximum(np.floor(gc[:, 1] + ey).astype(np.int64) - row0 + 1, 0)  # one span per row
    # per axis (a_u, a_v) of radius rad: |(x - gc_x)·a_u + dy·a_v| <= rad is the x interval
    # gc_x + dy·slope ± half with slope = -a_v / a_u, half = rad / |a_u|; an axis along v (a_u = 0) does
    # not bound x, only the rows (|dy·a_v| <= rad)
    axes = []
    for a, rad in ((ax, r[:, 0] / rs), (ay, r[:, 1] / rs)):
        flat = np.abs(a[:, 0]) < 1e-12
        safe = np.where(flat, 1.0, a[:, 0])
        axes.append((flat, np.where(flat, 0.0, -a[:, 1] / safe), np.where(flat, np.inf, rad / np.abs(safe)),
                     a[:, 1], rad))  # fmt: skip
    return _MemberCells(gc, row0, nrows, axes)


def _coverage(
    labels: np.ndarray, G: int, shape: np.ndarray, res: np.ndarray, mc: _MemberCells
) -> tuple[list[np.ndarray], np.ndarray, np.ndarray, np.ndarray]:
    """(covered per chunk, chunk [G], base [G], area [G]): the grids' coverage, in chunks of groups with
    bounded cells and, inside a chunk, members in batches of bounded span count."""
    cells = shape[:, 0] * shape[:, 1]
    chunk = (np.cumsum(cells) - cells) // _RASTER_CHUNK
    chunk = np.unique(chunk, return_inverse=True)[1]
    n_chunks = int(chunk.max()) + 1 if G else 0
    base = np.zeros(G, np.int64)
    covered = []
    area = np.zeros(G)
    cols_m = shape[labels, 1]
    for c in range(n_chunks):
        gsel = np.flatnonzero(chunk == c)
        gcells = cells[gsel]
        base[gsel] = np.cumsum(gcells) - gcells
        total = int(gcells.sum())
        start_m = base[labels] + mc.row0 * cols_m  # flat index of each member's first row, column 0
        diff = None
        members = np.flatnonzero(chunk[labels] == c)
        # members in batches of bounded span count (one group of many huge rectangles stays bounded too)
        batch = np.cumsum(mc.nrows[members]) // _RASTER_SPANS
        for b in np.unique(batch):
            first, after = _spans(members[batch == b], mc.nrows, mc.row0, mc.gc, mc.axes, cols_m, start_m)
            if diff is None:
                diff = np.bincount(first, minlength=total + 1)
            else:
                diff += np.bincount(first, minlength=total + 1)
            diff -= np.bincount(after, minlength=total + 1)
        if diff is None:
            diff = np.zeros(total + 1, np.int64)
        cov = np.cumsum(diff[:total]) > 0
        covered.append(cov)
        if len(gsel):
            counts = np.add.reduceat(cov, base[gsel], dtype=np.int64) if total else np.zeros(len(gsel))
            area[gsel] = counts * res[gsel] ** 2
    return covered, chunk, base, area


def _spans(
    msel: np.ndarray, nrows: np.ndarray, row0: np.ndarray, gc: np.ndarray, axes: list, cols_m: np.ndarray,
    start_m: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """The non-empty row spans of members `msel`: flat indices of each span's first cell and of the cell
    after its last."""
    cnt = nrows[msel]

    def rep(x: np.ndarray) -> np.ndarray:
        return np.repeat(x[msel], cnt)  # per member -> per span

    row_off = np.arange(int(cnt.sum())) - np.repeat(np.cumsum(cnt) - cnt, cnt)
    dy = rep(row0 - gc[:, 1]) + row_off
    gx = rep(gc[:, 0])
    lo_x = np.full(len(dy), -np.inf)
    hi_x = np.full(len(dy), np.inf)
    empty = np.zeros(len(dy), bool)
    for flat, slope, half, av, rad in axes:
        mid = dy * rep(slope)
        h = rep(half)
        np.maximum(lo_x, mid - h, out=lo_x)
        np.minimum(hi_x, mid + h, out=hi_x)
        if flat[msel].any():
            f = rep(flat)
            empty[f] |= np.abs(dy[f] * rep(av)[f]) > rep(rad)[f]
    cols = rep(cols_m)
    x0 = np.ceil(np.maximum(lo_x + gx, 0)).astype(np.int64)
    x1 = np.floor(np.minimum(hi_x + gx, cols - 2)).astype(np.int64)
    ok = (x0 <= x1) & ~empty
    start = (rep(start_m) + row_off * cols + x0)[ok]
    return start, start + (x1 - x0)[ok] + 1


def _boundary(grids: _Grids, k: int) -> np.ndarray:
    """Outer boundary polygon [B, 3] (in the plane) of the largest part of group k's union."""
    contours, _ = cv2.findContours(grids.mask(k), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    if not contours:
        return np.zeros((0, 3))
    big = max(contours, key=cv2.contourArea)
    big = cv2.approxPolyDP(big, 1.0, True)[:, 0, :].astype(np.float64)
    b = (big - _GRID_MARGIN) * grids.res[k] + grids.lo[k]
    return grids.cen[k] + b[:, :1] * grids.u[k] + b[:, 1:2] * grids.v[k]


def rotate_onto(a: np.ndarray, b: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Left-multiply rotations R [P, 3, 3] by the minimal rotation taking unit a -> unit b (per row).

    Rodrigues with w = a × b, c = a·b: x' = c x + w × x + w (w·x) / (1 + c), applied to R's columns.
    Opposite vectors (c = -1) get a half turn about an axis perpendicular to a.
    """
    w = np.cross(a, b)
    c = (a * b).sum(1)
    flip = c < -1 + 1e-9
    k = 1.0 / np.maximum(1.0 + c, 1e-9)
    out = np.empty_like(R)
    for j in range(3):
        x = R[:, :, j]
        out[:, :, j] = c[:, None] * x + np.cross(w, x) + w * ((w * x).sum(1) * k)[:, None]
    for idx in np.flatnonzero(flip):
        axis = np.cross(a[idx], np.eye(3)[int(np.argmin(np.abs(a[idx])))])
        axis /= np.linalg.norm(axis)
        out[idx] = (2 * np.outer(axis, axis) - np.eye(3)) @ R[idx]
    return out


def _finish(prims: Primitives, g: _Geometry, labels: np.ndarray, G: int, opt: MergeOptions) -> MergeResult:
    P = len(labels)
    n_g, d_g, cen_g = _refit(g, labels, G)
    # snap every primitive onto its group plane: centre projected, orientation turned n_i -> n_group
    # (groups are never merged across opposite normals, so 1 + n_i·n_g > 0)
    nl = n_g[labels]
    C_flat = g.C - ((nl * g.C).sum(1) + d_g[labels])[:, None] * nl
    R_flat = rotate_onto(g.N, nl, g.R)
    cen_g = cen_g - ((n_g * cen_g).sum(1) + d_g)[:, None] * n_g

    grids = _rasterise_groups(g, labels, G, R_flat, C_flat, n_g, cen_g)
    order = np.argsort(labels, kind="stable")  # members of each group in increasing index
    starts = np.searchsorted(labels[order], np.arange(G + 1))
    groups = []
    for k in np.flatnonzero(grids.area >= opt.min_area_m2):
        members = order[starts[k] : starts[k + 1]]
        area = float(grids.area[k])
        key = tuple(g.keys[members].min(0))
        groups.append((-round(area, 9), key, k, members, area, _boundary(grids, k)))
    groups.sort(key=lambda x: (x[0], x[1]))

    primitive_plane = np.zeros(P, np.int64)
    planes = []
    for new_id, (_, _, k, members, area, boundary) in enumerate(groups, start=1):
        primitive_plane[members] = new_id
        planes.append(
            PlaneInstance(
                id=new_id,
                normal=n_g[k].copy(),
                offset=float(d_g[k]),
                area_m2=area,
                colour=palette.colour(new_id),
                members=members,
                boundary=boundary,
                centroid=cen_g[k].copy(),
            )
        )

    assigned = primitive_plane > 0
    C_out = np.where(assigned[:, None], C_flat, g.C)
    R_out = np.where(assigned[:, None, None], R_flat, g.R)
    plane_params = np.concatenate([g.N, g.d[:, None]], 1)
    plane_params[assigned] = np.concatenate([nl, d_g[labels][:, None]], 1)[assigned]

    dev, dt = prims.centers.device, prims.centers.dtype
    flattened = Primitives(
        centers=torch.as_tensor(C_out, dtype=dt, device=dev),
        quats=rotmat_to_quat(torch.as_tensor(R_out, dtype=torch.float64)).to(dev, dt),
        radii=prims.radii.detach().clone(),
        view=prims.view.clone(),
        cell=prims.cell.clone(),
        level=prims.level.clone(),
        frame=prims.frame,
    )
    log.debug("merged %d primitives into %d instances (%d unassigned)", P, len(planes), (~assigned).sum())
    return MergeResult(planes, primitive_plane, flattened, plane_params)
