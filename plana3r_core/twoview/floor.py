"""The floor as a metric cue: the camera's height above it (docs/twoview.md, "The floor").

Two independent detectors, both in camera 1's frame (OpenCV: x right, y down, z forward) at the pipeline's
current metric scale, both returning a `FloorCue` (or None):

* `floor_from_points(X)` — **from the photos**: a robust plane fit (RANSAC, `RANSAC_ITERS` draws of 3
  points, inliers within `DIST_ABS` + `DIST_REL` × the point's depth, refitted, then tightened to 3 robust
  sigmas of the fit's own noise) to the pair's triangulated inlier matches (`PairGeometry.points_1`),
  repeated on the points left over (up to `MAX_PLANES` horizontal planes). It needs no learned depth: only
  the length unit of the points comes from the network's scale;
* `floor_from_planes(planes)` — **from the planes**: the merged plane instances (`planes.merge`), whose
  geometry is the network's own depth.

Rules:

* **upright photo**: a floor candidate's normal is within `UPRIGHT_TOL_DEG` (35°) of camera 1's up axis
  (−y); a photo rolled or pitched further than that from upright has no floor by this rule;
* **below the camera**: the camera lies on the normal's side of the plane (height > 0), at least
  `MIN_HEIGHT_REL` × the points' median depth (photos);
* **nothing below the floor** (photos): at most `MAX_BEYOND` of all points lie more than the inlier
  distance beyond (below) a candidate; a table top with the floor seen around it fails this, and so does
  a tilted fit across a wall's foot;
* **area and extent**: at least `MIN_INLIER_FRACTION` of the triangulated points (photos) or an area of at
  least `MIN_AREA_RATIO` × height² (planes); the 10–90 % range of the candidate's points along its longer
  in-plane axis at least `MIN_EXTENT_RATIO` × height;
* **floor, not table**: among the candidates left, those within `PARALLEL_DEG` of the best-supported one's
  normal (floors and table tops are parallel), the *lowest* (largest height) wins. A close-up of a table
  top with no floor in view passes all of these (it is the lowest plane seen); the fusion's plausibility
  gate refuses it (`fuse_scale`: an implied scale factor beyond ×`MAX_FACTOR` or ÷`MAX_FACTOR`);
* **height**: distance of camera 1 from the refitted plane (least squares on the inliers), at the current
  scale; `residual` = median |point-to-plane distance| / height; `confidence` =
  min(1, fraction / `FRACTION_REF`) · exp(−residual / `RESIDUAL_REF`).

Fusion (`fuse_scale`, pipeline step `_floor_scale`, `options.floor_prior`): the floor's scale factor is
`PRIOR.median_m` / height; the fused factor is the weighted geometric mean of 1 (the network) and that,
weights 1 / sigma_network² and confidence / sigma_floor² (`PRIOR`, fitted on the real training split by
scripts/research/floor_prior.py).  No floor, or a refused one: factor exactly 1.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

UPRIGHT_TOL_DEG = 35.0  # floor normal within this of camera 1's up axis (-y)
DIST_REL = (
    0.02  # RANSAC inlier: |point-to-plane distance| <= DIST_REL * point depth (triangulation noise ~ z)
)
DIST_ABS = 0.01  # ... plus this (metres at the current scale)
RANSAC_ITERS = 300
MAX_PLANES = 4  # horizontal planes tried (floor, tables, shelves)
MIN_INLIERS = 12
MIN_INLIER_FRACTION = 0.08  # of the triangulated points (the check: >= 8 % of the pixels)
MIN_EXTENT_RATIO = 0.6  # 10-90 % in-plane extent >= this * camera height
MAX_BEYOND = 0.05  # share of all points that may lie beyond (below) a floor candidate (noise, reflections)
MIN_HEIGHT_REL = 0.1  # camera height >= this * median point depth (a plane through the camera is no floor)
PARALLEL_DEG = 10.0  # candidates must be within this of the best-supported one's normal (floor // tables)
MIN_AREA_RATIO = 0.3  # planes detector: plane area >= this * height^2
FRACTION_REF = 0.3  # confidence 1 from this inlier fraction on
RESIDUAL_REF = 0.03  # relative residual at which the confidence drops to 1/e
UP = np.array([0.0, -1.0, 0.0])  # camera 1's up axis (OpenCV, y down)


@dataclass
class FloorCue:
    """A floor plane below camera 1 (camera-1 frame, current scale): normal·X + height = 0, normal up."""

    normal: np.ndarray  # [3] unit, facing the camera (up)
    height_m: float  # camera 1's distance to the plane, at the current scale
    source: str  # "photos" | "planes"
    support: int  # inlier points (photos) or member primitives (planes)
    fraction: float  # inlier share of the triangulated points (photos); area / height^2 (planes)
    residual: float  # median |distance| / height
    extent_m: float  # 10-90 % extent along the longer in-plane axis
    confidence: float  # 0..1
    plane_id: int | None = None  # planes detector: the instance id
    inliers: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))  # photos: point indices
    candidates: int = 0  # horizontal planes that passed the area and extent tests
    pixels: np.ndarray | None = None  # photos: [support, 2] the inliers' pixels in image 1 (uploaded)

    def tilt_deg(self) -> float:
        return float(np.degrees(np.arccos(np.clip(self.normal @ UP, -1.0, 1.0))))

    def scaled(self, factor: float) -> FloorCue:
        """The same plane after every length was multiplied by `factor`."""
        out = FloorCue(**{k: getattr(self, k) for k in self.__dataclass_fields__})
        out.height_m = self.height_m * factor
        out.extent_m = self.extent_m * factor
        return out


def _upright(n: np.ndarray) -> np.ndarray:
    return n @ UP >= np.cos(np.radians(UPRIGHT_TOL_DEG))


def _fit(P: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares plane n·X + h = 0 through P, n facing the origin side (the camera)."""
    mu = P.mean(0)
    _, _, Vt = np.linalg.svd(P - mu, full_matrices=False)
    n = Vt[-1]
    h = -float(n @ mu)
    if h < 0:
        n, h = -n, -h
    return n, h


def _extent(P: np.ndarray, n: np.ndarray) -> float:
    """10-90 % range of P along its longer in-plane principal axis."""
    Q = P - P.mean(0)
    Q = Q - np.outer(Q @ n, n)
    if len(Q) < 3:
        return 0.0
    _, _, Vt = np.linalg.svd(Q, full_matrices=False)
    s = Q @ Vt[0]
    lo, hi = np.percentile(s, [10, 90])
    return float(hi - lo)


def floor_from_points(X: np.ndarray | None, seed: int = 0) -> FloorCue | None:
    """The floor among triangulated points X [M, 3] (camera 1, current scale); None when there is none."""
    if X is None or len(X) < MIN_INLIERS:
        return None
    X = np.asarray(X, np.float64)
    M = len(X)
    tol = DIST_ABS + DIST_REL * np.abs(X[:, 2])
    rng = np.random.default_rng(seed)
    free = np.ones(M, bool)
    found: list[FloorCue] = []
    for _ in range(MAX_PLANES):
        idx = np.flatnonzero(free)
        if len(idx) < MIN_INLIERS:
            break
        trip = rng.integers(0, len(idx), size=(RANSAC_ITERS, 3))
        A, B, C = X[idx[trip[:, 0]]], X[idx[trip[:, 1]]], X[idx[trip[:, 2]]]
        N = np.cross(B - A, C - A)
        norm = np.linalg.norm(N, axis=1)
        ok = norm > 1e-12
        N = N[ok] / norm[ok, None]
        A = A[ok]
        N *= np.sign(N @ UP + 1e-12)[:, None]  # up-facing
        keep = _upright(N)
        if not keep.any():
            break
        N, A = N[keep], A[keep]
        D = -(N * A).sum(1)  # n·X + D = 0
        dist = np.abs(X[idx] @ N.T + D)  # [m, h]
        counts = (dist <= tol[idx, None]).sum(0)
        best = int(counts.argmax())
        inl = idx[dist[:, best] <= tol[idx]]
        if len(inl) < MIN_INLIERS:
            break
        for _refit in range(2):
            n, h = _fit(X[inl])
            inl = idx[np.abs(X[idx] @ n + h) <= tol[idx]]
            if len(inl) < 3:
                break
        if len(inl) >= MIN_INLIERS:  # tighten to the fit's own noise (3 robust sigmas of distance / depth)
            rel = np.abs(X[inl] @ n + h) / np.abs(X[inl, 2])
            tight = np.minimum(tol, DIST_ABS + 3 * 1.4826 * float(np.median(rel)) * np.abs(X[:, 2]))
            sel = inl[np.abs(X[inl] @ n + h) <= tight[inl]]
            if len(sel) >= MIN_INLIERS:
                n, h = _fit(X[sel])
        free[inl] = False
        if len(inl) < MIN_INLIERS or not _upright(n[None])[0] or h <= 0 or n @ UP <= 0:
            continue
        frac = len(inl) / M
        beyond = float(np.mean(X @ n + h < -tol))  # points seen through the plane: not the lowest surface
        if beyond > MAX_BEYOND or h < MIN_HEIGHT_REL * float(np.median(X[:, 2])):
            continue
        ext = _extent(X[inl], n)
        resid = float(np.median(np.abs(X[inl] @ n + h))) / h
        if frac < MIN_INLIER_FRACTION or ext < MIN_EXTENT_RATIO * h:
            continue
        conf = min(1.0, frac / FRACTION_REF) * float(np.exp(-resid / RESIDUAL_REF))
        found.append(FloorCue(n, h, "photos", len(inl), frac, resid, ext, conf, inliers=np.sort(inl)))
    if not found:
        return None
    ref = max(found, key=lambda c: c.support).normal  # floors and table tops are parallel; a plane that is
    found = [c for c in found if c.normal @ ref >= np.cos(np.radians(PARALLEL_DEG))]  # not is a fit across
    best_cue = max(found, key=lambda c: c.height_m)  # the lowest plane: the floor, not a table
    best_cue.candidates = len(found)
    return best_cue


def floor_from_planes(planes) -> FloorCue | None:
    """The floor among merged plane instances (`planes.merge.PlaneInstance`, camera-1 frame)."""
    found = []
    for p in planes:
        n, h = np.asarray(p.normal, np.float64), float(p.offset)
        if h <= 0 or not _upright(n[None])[0] or p.area_m2 < MIN_AREA_RATIO * h * h:
            continue
        ext = _extent(np.asarray(p.boundary, np.float64), n) if len(p.boundary) >= 3 else 0.0
        if ext < MIN_EXTENT_RATIO * h:
            continue
        ratio = p.area_m2 / (h * h)
        found.append(FloorCue(n, h, "planes", len(p.members), ratio, 0.0, ext, 1.0, plane_id=int(p.id)))
    if not found:
        return None
    best = max(found, key=lambda c: c.height_m)
    best.candidates = len(found)
    return best


@dataclass(frozen=True)
class HeightPrior:
    """Camera height above the floor and the two spreads (log space) the fusion weighs by."""

    median_m: float  # prior camera height
    sigma_floor: float  # spread of log camera height (training split, GT floors)
    sigma_network: float  # spread of the network's log scale error (training split)


# Fitted on the real training split only: scripts/research/floor_prior.py (docs/twoview.md, "The floor").
PRIOR = HeightPrior(median_m=1.50, sigma_floor=0.17, sigma_network=0.24)
MAX_FACTOR = 2.0  # a cue implying a scale change beyond x2 or /2 is refused (a tabletop taken for the floor)


@dataclass
class FloorFusion:
    """The fusion's decision: `factor` multiplies every length (1.0 = today's scale)."""

    factor: float
    floor_factor: float | None  # prior height / measured height (the cue's own scale correction)
    weight: float  # the cue's share of the geometric mean (0 = not used)
    reason: str


def fuse_scale(cue: FloorCue | None, prior: HeightPrior = PRIOR) -> FloorFusion:
    """Weighted geometric mean of the network's scale (factor 1) and the floor's (prior / height).

    Weights: 1 / sigma_network² for the network, confidence / sigma_floor² for the floor. No cue, or a cue
    outside the plausibility gate (MAX_FACTOR): factor exactly 1.0."""
    if cue is None or not np.isfinite(cue.height_m) or cue.height_m <= 0:
        return FloorFusion(1.0, None, 0.0, "no floor")
    s = prior.median_m / cue.height_m
    if abs(np.log(s)) > np.log(MAX_FACTOR):
        return FloorFusion(
            1.0, float(s), 0.0, f"floor implies a scale factor {s:.2f}: beyond x{MAX_FACTOR:g}"
        )
    w_f = cue.confidence / prior.sigma_floor**2
    w_n = 1.0 / prior.sigma_network**2
    w = w_f / (w_f + w_n)
    return FloorFusion(float(np.exp(w * np.log(s))), float(s), float(w), "network+floor")
