"""Gravity and the room's two horizontal axes from the line segments of every view (docs/api.md `gravity`).

`estimate_gravity(inputs)` works in view 1's camera frame (OpenCV axes).  Every view's segment normals
(`room.lines`) are rotated into it by the rotation of T_1_from_k, so one RANSAC sees the lines of all views:

0. **Which views are fused.** Each view alone gives its top `AGREE_TOP` vertical candidates (steps 1-2 on
   its own segments, through its rotation); view k joins the fused vote when one of them lies within
   `AGREE_DEG` of one of view 1's (a wrong relative rotation would put its lines' vertical elsewhere and
   split the vote); a view without a candidate of its own joins.  This is also a check of the pose step:
   `Gravity.extras["view_vertical_deg"]` (docs/runs/2026-12-25-gravity.md).
1. **Vertical vanishing direction.** `RANSAC_DRAWS` draws of two segments that are steep in their own image
   (more than `STEEP_DEG` from the image's horizontal); the direction `d = n_i × n_j`, kept when within
   `VERTICAL_GATE_DEG` of camera 1's up axis (−y); its support is the summed relative length of all the
   segments with `|n · d| < sin INLIER_DEG`.  The best hypotheses that lie `DISTINCT_DEG` apart are the
   candidates; each is refitted (the eigenvector of the smallest eigenvalue of `Σ w n nᵀ` over its inliers,
   twice).
2. **Checks of each candidate** (`Candidate`, all kept in `Gravity.extras["candidates"]`):
   `support` (line support), `views` (the share of the views with lines whose own segments support it at
   least half as well as their best candidate: agreement between the views), `triple` (the share of the
   other segments that fall on two orthogonal horizontal vanishing directions: the orthogonal triple),
   `network` (the share of the network's primitive area whose normal lies within `NETWORK_TOL_DEG` of it)
   and `floor` (its angle to the floor found in the matches, `twoview/floor.py`).
3. **Choice** (`choose`): the candidate with the largest `support · (1 + W_TRIPLE · triple) ·
   (1 + W_VIEWS · views) · (1 + W_NETWORK · network) · (1 + W_FLOOR · [floor within FLOOR_AGREE_DEG])`.
   The weights are the ones measured best (docs/runs/2026-12-25-gravity.md).
4. **Horizontal axes.** Every other segment gives the one horizontal direction in its interpretation plane,
   `h = n × up`; a 1-D RANSAC on its azimuth modulo 90° (the `MAX_AXIS_HYPOTHESES` longest segments
   propose, all vote; tolerance `AXIS_TOL_DEG`), refitted by the circular mean of 4 × azimuth, gives the
   two orthogonal room axes; an axis is reported when its own family has at least `MIN_AXIS_SEGMENTS`
   segments (the better supported first).
5. **Confidence and fall-back.** confidence = (1 − exp(−inliers / `SUPPORT_REF`)) × (1 + margin) / 2,
   margin = 1 − the runner-up's score / the winner's; agreement with the floor halves the rest to 1.
   Fewer than `MIN_SEGMENTS` supporting segments, or a confidence under `MIN_CONFIDENCE`: the lines do not
   decide, and the fall-back is, in order, the floor in the matches (`floor`), the network's upward
   primitives (`network`, at least `MIN_NETWORK_AREA` of their area), else the camera held upright (`none`),
   each with its reason.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace

import numpy as np

from plana3r_core.room.frame import CAMERA_UP, Gravity
from plana3r_core.room.lines import Segments

STEEP_DEG = 45.0  # vertical candidates: segments steeper than this in their own image
VERTICAL_GATE_DEG = 40.0  # a vertical hypothesis lies within this of camera 1's up axis
INLIER_DEG = 1.5  # |n · d| < sin(this): the segment passes through the vanishing point
RANSAC_DRAWS = 500  # for one view; + RANSAC_DRAWS_PER_VIEW per further view
RANSAC_DRAWS_PER_VIEW = 300
MAX_DRAWS = 2000
DISTINCT_DEG = 10.0  # candidates at least this far apart
MAX_CANDIDATES = 4
AXIS_TOL_DEG = 2.0  # horizontal axes: azimuth tolerance
MIN_AXIS_SEGMENTS = 4
MAX_AXIS_HYPOTHESES = 300
NETWORK_TOL_DEG = 20.0  # a primitive votes for a vertical candidate when its normal is within this of it
NETWORK_UPRIGHT_DEG = 35.0  # the network fall-back: upward primitives within this of camera 1's up axis
MIN_NETWORK_AREA = 0.1  # ... at least this share of the primitives' area
FLOOR_AGREE_DEG = 5.0
W_TRIPLE = 1.0
W_VIEWS = 0.0
W_NETWORK = 1.0
W_FLOOR = 1.0
MIN_SEGMENTS = 8  # supporting segments for the lines to decide
AGREE_DEG = 5.0  # view k is fused when one of its own top-2 verticals lies this close to one of view 1's
AGREE_TOP = 2
MIN_CONFIDENCE = 0.2
SUPPORT_REF = 15.0  # the probe's "fewer than about 15 supporting segments are risky"


@dataclass
class GravityInputs:
    """What the estimate is computed from (all in view 1's camera frame)."""

    segments: list[Segments]  # per view (an empty Segments for a view without lines)
    R_1_from: list[np.ndarray]  # [3, 3] per view: the rotation of T_1_from_k
    floor_normal: np.ndarray | None = None  # the floor in the matches (twoview.floor.FloorCue.normal), up
    floor_height_m: float | None = None  # camera 1's height above it
    network_normals: np.ndarray | None = None  # [P, 3] the network's primitive normals
    network_areas: np.ndarray | None = None  # [P] their areas (m²)


@dataclass
class Candidate:
    """One vertical hypothesis and its checks."""

    up: np.ndarray
    support: float  # summed relative length of its inlier segments
    inliers: int
    views: float = 0.0
    triple: float = 0.0
    horizontal: float = 0.0  # summed relative length of the segments on its two horizontal axes
    network: float | None = None
    floor_deg: float | None = None
    score: float = 0.0
    axes: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    axis_support: list[int] = field(default_factory=list)

    def summary(self) -> dict:
        d = asdict(self)
        d["up"] = [float(x) for x in self.up]
        d["axes"] = [[float(x) for x in a] for a in self.axes]
        return d


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip(abs(float(a @ b)) / (np.linalg.norm(a) * np.linalg.norm(b)),
                                              -1.0, 1.0))))  # fmt: skip


def _stack(inputs: GravityInputs):
    N, w, steep, view = [], [], [], []
    for k, (seg, R) in enumerate(zip(inputs.segments, inputs.R_1_from, strict=True)):
        if not len(seg):
            continue
        N.append(seg.rotated(R))
        w.append(seg.weight)
        steep.append(seg.image_angle_deg() > STEEP_DEG)
        view.append(np.full(len(seg), k))
    if not N:
        return np.zeros((0, 3)), np.zeros(0), np.zeros(0, bool), np.zeros(0, int)
    return np.concatenate(N), np.concatenate(w), np.concatenate(steep), np.concatenate(view)


def _refit(N: np.ndarray, w: np.ndarray, d: np.ndarray, sin_tol: float) -> tuple[np.ndarray, np.ndarray]:
    """The direction most orthogonal to the inliers' normals (twice), oriented up; (d, inlier mask)."""
    for _ in range(2):
        inl = np.abs(N @ d) < sin_tol
        if inl.sum() < 2:
            break
        M = (N[inl] * w[inl, None]).T @ N[inl]
        d = np.linalg.eigh(M)[1][:, 0]
    if d @ CAMERA_UP < 0:
        d = -d
    return d, np.abs(N @ d) < sin_tol


def _horizontal_axes(N: np.ndarray, w: np.ndarray, up: np.ndarray, vertical: np.ndarray):
    """(axes [k, 3], per-axis supporting segments, share of the non-vertical weight on the two axes)."""
    e1 = np.array([1.0, 0.0, 0.0]) - up[0] * up
    if np.linalg.norm(e1) < 1e-6:
        e1 = np.array([0.0, 0.0, 1.0]) - up[2] * up
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(up, e1)
    h = np.cross(N, up)
    hn = np.linalg.norm(h, axis=1)
    use = ~vertical & (hn > np.sin(np.radians(5.0)))  # an interpretation plane that is not horizontal
    if use.sum() < MIN_AXIS_SEGMENTS:
        return np.zeros((0, 3)), [], 0.0, 0.0
    phi = np.arctan2(h[use] @ e2, h[use] @ e1)
    ww = w[use]
    q = np.pi / 2
    tol = np.radians(AXIS_TOL_DEG)
    hyp = np.argsort(-ww)[:MAX_AXIS_HYPOTHESES]  # the longest segments propose, all of them vote
    diff = np.abs((phi[hyp, None] - phi[None, :] + q / 2) % q - q / 2)  # [H, S] azimuth difference mod 90°
    score = (diff < tol) @ ww
    inl = diff[int(score.argmax())] < tol
    z = np.sum(ww[inl] * np.exp(4j * phi[inl]))
    phi0 = float(np.angle(z) / 4)
    out = []
    for a in (phi0, phi0 + q):  # each family: within tol of its azimuth, modulo 180°
        fam = np.abs((phi - a + np.pi / 2) % np.pi - np.pi / 2) < tol
        out.append((int(fam.sum()), np.cos(a) * e1 + np.sin(a) * e2))
    share = float(ww[inl].sum() / max(ww.sum(), 1e-12))
    on_axes = float(ww[inl].sum())
    out.sort(key=lambda t: -t[0])
    axes = [v for c, v in out if c >= MIN_AXIS_SEGMENTS]
    support = [c for c, _ in out if c >= MIN_AXIS_SEGMENTS]
    return (np.array(axes) if axes else np.zeros((0, 3))), support, share, on_axes


def network_up(normals: np.ndarray | None, areas: np.ndarray | None) -> tuple[np.ndarray | None, float]:
    """The network's up: the area-weighted direction of its upward (or downward) primitives within
    NETWORK_UPRIGHT_DEG of camera 1's up axis, refined on those within NETWORK_TOL_DEG; (up, area share)."""
    if normals is None or areas is None or not len(normals):
        return None, 0.0
    n = np.asarray(normals, np.float64)
    a = np.asarray(areas, np.float64)
    n = n * np.sign(n @ CAMERA_UP + 1e-12)[:, None]  # ceilings face down: the same axis
    sel = n @ CAMERA_UP > np.cos(np.radians(NETWORK_UPRIGHT_DEG))
    if not sel.any():
        return None, 0.0
    d = (n[sel] * a[sel, None]).sum(0)
    d /= np.linalg.norm(d)
    for _ in range(2):
        near = n @ d > np.cos(np.radians(NETWORK_TOL_DEG))
        if not near.any():
            break
        d = (n[near] * a[near, None]).sum(0)
        d /= np.linalg.norm(d)
    share = float(a[n @ d > np.cos(np.radians(NETWORK_TOL_DEG))].sum() / max(a.sum(), 1e-12))
    return d, share


def _network_vote(inputs: GravityInputs, d: np.ndarray) -> float | None:
    if inputs.network_normals is None or not len(inputs.network_normals):
        return None
    n, a = np.asarray(inputs.network_normals, np.float64), np.asarray(inputs.network_areas, np.float64)
    return float(a[np.abs(n @ d) > np.cos(np.radians(NETWORK_TOL_DEG))].sum() / max(a.sum(), 1e-12))


def vertical_candidates(inputs: GravityInputs, seed: int = 0, checks: bool = True) -> list[Candidate]:
    """The distinct vertical hypotheses of the fused segments, with their checks (module doc, 1-2; checks
    False: the refitted candidates only)."""
    N, w, steep, view = _stack(inputs)
    cand = np.flatnonzero(steep)
    if len(cand) < 2:
        return []
    rng = np.random.default_rng(seed)
    views = np.unique(view)
    draws = min(MAX_DRAWS, RANSAC_DRAWS + RANSAC_DRAWS_PER_VIEW * (len(views) - 1))
    i, j = rng.choice(cand, draws), rng.choice(cand, draws)
    D = np.cross(N[i], N[j])
    norm = np.linalg.norm(D, axis=1)
    ok = (i != j) & (norm > 1e-6)
    D = D[ok] / norm[ok, None]
    D *= np.sign(D @ CAMERA_UP + 1e-12)[:, None]
    D = D[np.cos(np.radians(VERTICAL_GATE_DEG)) <= D @ CAMERA_UP]
    if not len(D):
        return []
    sin_tol = np.sin(np.radians(INLIER_DEG))
    inl = np.abs(N @ D.T) < sin_tol  # [S, M]
    score = w @ inl
    picked: list[Candidate] = []
    alive = score > 0
    cos_distinct = np.cos(np.radians(DISTINCT_DEG))
    while len(picked) < MAX_CANDIDATES and alive.any():
        m = int(np.argmax(np.where(alive, score, -1.0)))
        alive[m] = False
        d, mask = _refit(N, w, D[m], sin_tol)
        if any(_angle_deg(d, c.up) < DISTINCT_DEG for c in picked):
            continue
        picked.append(Candidate(d, float(w[mask].sum()), int(mask.sum())))
        alive &= np.abs(D @ d) < cos_distinct  # hypotheses near a candidate are that candidate
    if not checks:
        return picked
    # agreement between the views: each view's support of a candidate against its best one's
    per_view = {k: np.array([float(w[(view == k) & (np.abs(N @ c.up) < sin_tol)].sum()) for c in picked])
                for k in views}  # fmt: skip
    for c_i, c in enumerate(picked):
        good = [s[c_i] >= 0.5 * s.max() for s in per_view.values() if s.max() > 0]
        c.views = float(np.mean(good)) if good else 0.0
        vertical = np.abs(N @ c.up) < sin_tol
        c.axes, c.axis_support, c.triple, c.horizontal = _horizontal_axes(N, w, c.up, vertical)
        c.network = _network_vote(inputs, c.up)
        if inputs.floor_normal is not None:
            c.floor_deg = _angle_deg(c.up, np.asarray(inputs.floor_normal, np.float64))
    return picked


def choose(cands: list[Candidate], w_triple: float = W_TRIPLE, w_views: float = W_VIEWS,
           w_network: float = W_NETWORK, w_floor: float = W_FLOOR) -> int:  # fmt: skip
    """Index of the chosen candidate (module doc, 3); sets each candidate's score."""
    for c in cands:
        floor = c.floor_deg is not None and c.floor_deg <= FLOOR_AGREE_DEG
        c.score = (c.support * (1 + w_triple * c.triple) * (1 + w_views * c.views)
                   * (1 + w_network * (c.network or 0.0)) * (1 + w_floor * floor))  # fmt: skip
    return int(np.argmax([c.score for c in cands]))


def _fallback(inputs: GravityInputs, why: str) -> Gravity:
    if inputs.floor_normal is not None:
        up = np.asarray(inputs.floor_normal, np.float64)
        return Gravity(up=up / np.linalg.norm(up), source="floor", confidence=0.5,
                       reason=f"{why}; the floor found in the matches gives the vertical",
                       floor_height_m=inputs.floor_height_m)  # fmt: skip
    up, share = network_up(inputs.network_normals, inputs.network_areas)
    if up is not None and share >= MIN_NETWORK_AREA:
        return Gravity(up=up, source="network", confidence=0.2,
                       reason=f"{why}; no floor in the matches; the network's upward primitives "
                       f"({share:.0%} of their area) give the vertical")  # fmt: skip
    return Gravity.upright(f"{why}; no floor in the matches and no upward primitives of the network: the "
                           "camera is taken as held upright")  # fmt: skip


def _view_inputs(inputs: GravityInputs, k: int) -> GravityInputs:
    return GravityInputs([inputs.segments[k]], [inputs.R_1_from[k]])


def consistent_views(inputs: GravityInputs, seed: int = 0) -> tuple[list[int], dict[int, float | None]]:
    """The views whose own lines agree with view 1's through their rotation (module doc, 0), and per view
    k > 0 the smallest angle between its own top verticals and view 1's (None: one of them has none)."""
    n = len(inputs.segments)
    first = vertical_candidates(_view_inputs(inputs, 0), seed, checks=False)[:AGREE_TOP] if n > 1 else []
    keep, angles = [0], {}
    for k in range(1, n):
        own = vertical_candidates(_view_inputs(inputs, k), seed, checks=False)[:AGREE_TOP]
        angles[k] = min((_angle_deg(a.up, b.up) for a in first for b in own), default=None)
        if angles[k] is None or angles[k] <= AGREE_DEG:
            keep.append(k)
    return keep, angles


def estimate_gravity(inputs: GravityInputs, seed: int = 0, **weights) -> Gravity:
    """Gravity of the scene in view 1's frame (module doc); `weights` override W_* of `choose`."""
    keep, angles = consistent_views(inputs, seed)
    dropped = [k for k in range(len(inputs.segments)) if k not in keep]
    full = inputs
    if dropped:
        inputs = replace(inputs, segments=[inputs.segments[k] for k in keep],
                         R_1_from=[inputs.R_1_from[k] for k in keep])  # fmt: skip
    cands = vertical_candidates(inputs, seed)
    n_total = int(sum(len(s) for s in full.segments))
    if not cands:
        return _fallback(inputs, f"no vertical vanishing point among {n_total} line segments")
    best = choose(cands, **weights)
    c = cands[best]
    others = sorted((x.score for i, x in enumerate(cands) if i != best), reverse=True)
    margin = 1.0 - (others[0] / c.score if others else 0.0)
    conf = (1.0 - np.exp(-c.inliers / SUPPORT_REF)) * (0.5 + 0.5 * margin)
    if c.floor_deg is not None and c.floor_deg <= FLOOR_AGREE_DEG:
        conf = 1.0 - (1.0 - conf) * 0.5
    extras = {"candidates": [x.summary() for x in cands], "chosen": best, "segments_total": n_total,
              "views_fused": keep, "view_vertical_deg": angles}  # fmt: skip
    if c.inliers < MIN_SEGMENTS or conf < MIN_CONFIDENCE:
        why = (f"the lines do not decide: {c.inliers} segments support the best vertical (at least "
               f"{MIN_SEGMENTS}), confidence {conf:.2f} (at least {MIN_CONFIDENCE})")  # fmt: skip
        g = _fallback(inputs, why)
        g.n_segments, g.extras = c.inliers, extras
        return g
    height = None
    if inputs.floor_normal is not None and c.floor_deg is not None and c.floor_deg <= FLOOR_AGREE_DEG:
        height = inputs.floor_height_m  # the floor agrees with the lines: its height sets z = 0
    reason = (f"{c.inliers} of {n_total} line segments meet at the vertical vanishing point "
              f"({len(cands)} candidate(s); margin {margin:.2f})")  # fmt: skip
    if c.floor_deg is not None:
        reason += f"; the floor in the matches is {c.floor_deg:.1f} deg from it"
    if dropped:
        views = ", ".join(str(k + 1) for k in dropped)
        reason += (f"; view(s) {views} not fused: their own vertical is more than {AGREE_DEG:g} deg from "
                   "view 1's through the relative rotation")  # fmt: skip
    return Gravity(up=c.up, axes=c.axes, source="lines", confidence=float(np.clip(conf, 0.0, 1.0)),
                   n_segments=c.inliers, reason=reason, floor_height_m=height, extras=extras)  # fmt: skip
