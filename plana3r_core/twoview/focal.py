"""A shared focal length from the matches, for views whose K is only a prior (docs/twoview.md, "Focal").

    est = estimate_focal([matches_01, matches_12], size=(W, H), centre=(cx, cy), prior_focal=f_prior)
    f = est.focal_px if est.reliable else f_prior  # est.reason says why (not)

Model: every view of the group has the same unknown focal length f (square pixels, no skew) and the
principal point `centre` (the image centre).  Two views with K = diag(f, f, 1) (+ centre) and a relative
pose (R, t) satisfy u2ᵀ K⁻ᵀ [t]x R K⁻¹ u1 = 0; a wrong f leaves residuals that no (R, t) removes, so the
number of essential-matrix inliers peaks near the true f.

0. Fewer than `MIN_MATCHES` matches over the pairs: the prior (nothing else runs).
1. 1-D search: for `GRID_STEPS` focal lengths spaced evenly in log f between `MIN_FOCAL_FACTOR` and
   `MAX_FOCAL_FACTOR` times the long side, an essential matrix per pair (OpenCV USAC_MAGSAC on normalised
   coordinates with that f, threshold `INLIER_PX` pixels; at most `MAX_SEARCH_MATCHES` matches per pair);
   its inliers are the matches whose Sampson distance (pixels) is at most `INLIER_PX`; the counts are summed
   over the pairs.  The best f is the grid value with the most inliers, the curve smoothed over 3
   neighbours first (RANSAC noise).  Fewer than `MIN_INLIERS` inliers there: the prior (step 4 from fewer
   inliers was worse than the prior on HoloLens, docs/quality.md Run 10).
   A camera that turned about its centre, or one plane: COLMAP's homography of each pair (LO-RANSAC,
   `ROTATION_INLIER_PX`).  The rotation-only model x2 ∝ K R K⁻¹ x1 (Hartley's self-calibration of a rotating
   camera: K⁻¹ H K must be a rotation) is fitted with f free (1-D search with the rotation by Kabsch on the
   homography's inliers, then f and every R refined on the robust transfer error).  If it explains at least
   `ROTATION_SHARE` of the essential matrix's inliers, the essential matrix is degenerate and this model
   decides: its f when its cost rises by `MIN_ROTATION_RISE` at f / `PROFILE_RATIO` or f x `PROFILE_RATIO`
   and f is inside the search, else the prior (a turn about the optical axis, a camera that hardly moved).
   (One plane does not determine f either, but a homography within `ROTATION_INLIER_PX` explains 80 % of the
   essential matrix's inliers on 23 of 80 DeMoN pairs, whose scenes are not one plane: no plane test here;
   docs/quality.md, Run 10.)
2. Refinement with f free: from the best grid f and its poses, f (shared) and every pair's (R, t) minimise
   the robust Sampson distance in pixels (soft-L1, scale `INLIER_PX`; `scipy.optimize.least_squares`), f
   within `REFINE_RANGE` of the grid value.  The inliers at a grid f favour that f, so the refinement runs
   `REFINE_ROUNDS` times, each on the matches within `REFINE_INLIER_PX` of the previous model.  Its
   Gauss-Newton covariance gives the standard error of ln f (`log_sd`).
3. The matches alone determine f (the refined f is used) unless:
   * the best grid value at a bound of the search (the true f is probably outside it);
   * a flat curve: the lower of the two (smoothed) inlier counts at f / `FLAT_RATIO` and f x `FLAT_RATIO`
     is more than `FLAT_FRACTION` of the best count (the matches hardly prefer a focal length: a camera that
     only turned or only moved, one plane, optical axes that meet);
   * the median rotation-compensated parallax of the inliers below `MIN_PARALLAX_PX`;
   * the refined f at a bound of its range;
   * a flat cost profile: with every pair's (R, t) re-fitted at f / `PROFILE_RATIO` and at f x
     `PROFILE_RATIO` (same matches), the lower of the two robust costs is less than `MIN_PROFILE_RISE` above
     the cost at f.  This is the test that matters on real and rendered photos: the standard error of ln f
     from the Gauss-Newton covariance (`log_sd`) is reported but is too optimistic there (2 % on pairs 40 %
     off), so only a value above `MAX_LOG_SD` rejects.
4. Where step 3 says the matches alone do not determine f, they are combined with the
   prior instead of being dropped: the profile of the matches' cost over ln f, C(f) = ½ Σ ln(1 + r²) with r
   the Sampson distance in pixels of every match (at most `MAX_SEARCH_MATCHES` per pair) and (R, t)
   re-fitted at each of `PROFILE_STEPS` focal lengths over the search range (continuation from the best grid
   f: each f starts from its neighbour's pose), is half the negative log-likelihood of Cauchy-distributed
   errors of scale `INLIER_PX` (an outlier adds ≈ ½ ln r², nearly the same at every f, so no inlier set is
   chosen); the prior is log-normal around `prior_focal` with standard deviation `PRIOR_LOG_SD`.  f is the
   minimum of C(f) − min C + (ln f − ln f_prior)² / (2 PRIOR_LOG_SD²) (a parabola through the grid minimum
   and its neighbours).  A flat profile leaves the prior; a partly informative one moves f toward its minimum.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from plana3r_core.twoview.match import Matches

log = logging.getLogger(__name__)

MIN_FOCAL_FACTOR = 0.4  # search bounds: f / long side (horizontal field of view ≈ 103° for 4:3 ...)
MAX_FOCAL_FACTOR = 2.5  # ... to ≈ 23°)
GRID_STEPS = 25  # log-spaced focal lengths of the 1-D search (≈ 8 % apart)
INLIER_PX = 1.0  # Sampson distance of an inlier (pixels), also the MAGSAC threshold
CONFIDENCE = 0.999
MAX_SEARCH_MATCHES = 1000  # the 1-D search uses at most this many matches per pair (evenly strided; time)
MIN_MATCHES = 40  # matches over the pairs needed to try
MIN_INLIERS = 40  # inliers at the best focal length (fewer: the prior; step 4 from fewer was worse, Run 10)
FLAT_RATIO = 1.5  # the curve is tested at f / 1.5 and f x 1.5 ...
FLAT_FRACTION = 0.97  # ... where at least one count must drop below this fraction of the best
MIN_PARALLAX_PX = 2.0  # median rotation-compensated parallax of the inliers (angle x f) at least this
REFINE_RANGE = 1.5  # the refinement may move f by at most this factor from the best grid value
REFINE_ROUNDS = 3  # refinements, each on the inliers of the previous one's model
REFINE_INLIER_PX = 2.0  # ... Sampson distance (pixels) of those inliers
PROFILE_RATIO = 1.2  # the cost profile is probed at f / 1.2 and f x 1.2 ...
MIN_PROFILE_RISE = 0.1  # ... where the lower of the two costs must be at least 10 % above the cost at f
MAX_LOG_SD = 0.15  # standard error of ln f from the refinement above this (≈ 15 %): not determined
ROTATION_INLIER_PX = 2.0  # transfer error (pixels) of an inlier of the rotation-only model, also its RANSAC's
ROTATION_SHARE = 0.8  # the rotation-only model explains the pair when its inliers are at least this share of
#   the essential matrix's (COLMAP's max_H_inlier_ratio for "the homography explains the matches")
MIN_ROTATION_RISE = 0.1  # its cost profile at f / PROFILE_RATIO or f x PROFILE_RATIO rises at least this much
PROFILE_STEPS = 37  # step 4: the cost profile at this many focal lengths, log-spaced over the search (≈ 5 %)
PRIOR_LOG_SD = 0.4  # step 4: the prior's spread, a standard deviation of ln f (x/÷ 1.5)

SOURCE = "matches"  # intrinsics_source of a view whose focal length was estimated here


@dataclass
class FocalEstimate:
    """What the matches say about the shared focal length of a group of views."""

    reliable: bool
    reason: str  # why it is (not) used; human-readable
    focal_px: float | None = None  # refined focal length (None when no estimate at all)
    grid_focal_px: float | None = None  # best value of the 1-D search
    log_sd: float | None = None  # standard error of ln(focal_px) from the refinement
    profile_rise: float | None = None  # relative rise of the cost at f / PROFILE_RATIO or f x PROFILE_RATIO
    inliers: int = 0  # inliers at the best grid focal length (all pairs)
    matches: int = 0
    pairs: int = 0
    curve: list[tuple[float, int]] = field(default_factory=list)  # (focal, inliers) of the search

    def summary(self, prior_focal_px: float) -> dict:
        """JSON-friendly fields for a view's extras / result.json (`views[k].focal_estimate`)."""
        return {
            "used": self.reliable,
            "reason": self.reason,
            "focal_px": self.focal_px,
            "prior_focal_px": float(prior_focal_px),
            "inliers": self.inliers,
            "matches": self.matches,
            "pairs": self.pairs,
        }


def _skew(t: np.ndarray) -> np.ndarray:
    return np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])


def _rodrigues(w: np.ndarray) -> np.ndarray:
    th = float(np.linalg.norm(w))
    if th < 1e-12:
        return np.eye(3) + _skew(w)
    k = _skew(w / th)
    return np.eye(3) + math.sin(th) * k + (1 - math.cos(th)) * (k @ k)


def _normalised(p: np.ndarray, f: float, centre: tuple[float, float]) -> np.ndarray:
    return (p - np.asarray(centre)) / f


def sampson_px(E: np.ndarray, p1: np.ndarray, p2: np.ndarray, f: float, centre) -> np.ndarray:
    """Sampson distances in pixels of pixel correspondences under the essential matrix E with K(f, centre).

    With square pixels the pixel Sampson distance of F = K⁻ᵀ E K⁻¹ is f times the normalised one."""
    x1 = np.c_[_normalised(p1, f, centre), np.ones(len(p1))]
    x2 = np.c_[_normalised(p2, f, centre), np.ones(len(p2))]
    Ex1 = x1 @ E.T
    Etx2 = x2 @ E
    num = np.einsum("ij,ij->i", x2, Ex1)
    den = Ex1[:, 0] ** 2 + Ex1[:, 1] ** 2 + Etx2[:, 0] ** 2 + Etx2[:, 1] ** 2
    return f * num / np.sqrt(np.maximum(den, 1e-30))


def _essential(m: Matches, f: float, centre) -> np.ndarray | None:
    import cv2

    x1, x2 = _normalised(m.p1, f, centre), _normalised(m.p2, f, centre)
    try:
        E, _ = cv2.findEssentialMat(
            x1, x2, np.eye(3), method=cv2.USAC_MAGSAC, prob=CONFIDENCE, threshold=INLIER_PX / f
        )
    except cv2.error as err:
        log.debug("essential matrix failed: %s", err)
        return None
    if E is None or E.shape[0] < 3 or E.shape[1] != 3:
        return None
    return E[:3]


def _inliers(m: Matches, f: float, centre) -> tuple[np.ndarray, np.ndarray | None]:
    """Inlier mask (Sampson distance <= INLIER_PX) of the essential matrix found with focal f."""
    E = _essential(m, f, centre)
    if E is None:
        return np.zeros(len(m), bool), None
    return np.abs(sampson_px(E, m.p1, m.p2, f, centre)) <= INLIER_PX, E


def _pose(E: np.ndarray, m: Matches, mask: np.ndarray, f: float, centre):
    """(R, t) of E in front of both cameras (OpenCV's x2 = R x1 + t)."""
    import cv2

    x1, x2 = _normalised(m.p1[mask], f, centre), _normalised(m.p2[mask], f, centre)
    _, R, t, _ = cv2.recoverPose(E, x1, x2, np.eye(3))
    return R, t[:, 0] / max(np.linalg.norm(t), 1e-30)


def _parallax_px(R: np.ndarray, m: Matches, mask: np.ndarray, f: float, centre) -> float:
    a = np.c_[_normalised(m.p1[mask], f, centre), np.ones(int(mask.sum()))] @ R.T
    b = np.c_[_normalised(m.p2[mask], f, centre), np.ones(int(mask.sum()))]
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    return float(np.median(np.arccos(np.clip(np.einsum("ij,ij->i", a, b), -1.0, 1.0)))) * f


def _refine(
    f0: float,
    poses: list,
    sets: list[tuple[np.ndarray, np.ndarray]],
    centre,
    lo: float,
    hi: float,
    fixed: bool = False,
    loss: str = "soft_l1",
):
    """(f, [(R, t) per pair], standard error of ln f): the robust pixel Sampson error of `sets` minimised,
    f shared and within [lo, hi]; `fixed`: (cost, [(R, t)]) at f0 with the robust loss `loss`."""
    from scipy.optimize import least_squares

    bases = []
    for _, t0 in poses:
        e1 = np.cross(t0, [1.0, 0, 0] if abs(t0[0]) < 0.9 else [0, 1.0, 0])
        e1 /= np.linalg.norm(e1)
        bases.append((e1, np.cross(t0, e1)))

    def unpack(p: np.ndarray):
        out = []
        for k, ((R0, t0), (e1, e2)) in enumerate(zip(poses, bases, strict=True)):
            q = p[1 + 5 * k : 6 + 5 * k]
            t = t0 + q[3] * e1 + q[4] * e2
            out.append((_rodrigues(q[:3]) @ R0, t / np.linalg.norm(t)))
        return math.exp(p[0]), out

    def residuals(p: np.ndarray) -> np.ndarray:
        f, rts = unpack(p)
        return np.concatenate(
            [sampson_px(_skew(t) @ R, p1, p2, f, centre) for (R, t), (p1, p2) in zip(rts, sets, strict=True)]
        )

    if fixed:  # (R, t) only, at f0: the profile of the cost over f
        res = least_squares(
            lambda q: residuals(np.r_[math.log(f0), q]), np.zeros(5 * len(poses)), loss=loss,
            f_scale=INLIER_PX, method="trf", x_scale=1e-2, max_nfev=100,
        )  # fmt: skip
        return float(res.cost), unpack(np.r_[math.log(f0), res.x])[1]
    x0 = np.zeros(1 + 5 * len(poses))
    lower, upper = np.full_like(x0, -np.inf), np.full_like(x0, np.inf)
    lower[0], upper[0] = math.log(lo), math.log(hi)
    x0[0] = min(max(math.log(f0), lower[0] + 1e-9), upper[0] - 1e-9)
    res = least_squares(residuals, x0, bounds=(lower, upper), loss="soft_l1", f_scale=INLIER_PX, method="trf",
                        x_scale=np.r_[0.05, np.full(5 * len(poses), 1e-2)], max_nfev=100)  # fmt: skip
    # standard error of log f: Gauss-Newton covariance (robust-loss Jacobian) x the residuals' robust variance
    sigma_r = 1.4826 * float(np.median(np.abs(res.fun))) if res.fun.size else float("inf")
    try:
        cov = np.linalg.inv(res.jac.T @ res.jac)
        sd = math.sqrt(max(float(cov[0, 0]), 0.0)) * sigma_r
    except np.linalg.LinAlgError:
        sd = float("inf")
    f, rts = unpack(res.x)
    return f, rts, sd


def _transfer_px(f: float, R: np.ndarray, p1: np.ndarray, p2: np.ndarray, centre) -> np.ndarray:
    """Pixel distance between p2 and p1 mapped by the rotation-only model (the homography K R K⁻¹)."""
    x = np.c_[_normalised(p1, f, centre), np.ones(len(p1))] @ R.T
    z = np.where(x[:, 2] > 1e-6, x[:, 2], 1.0)
    d = np.linalg.norm(x[:, :2] / z[:, None] * f + np.asarray(centre) - p2, axis=1)
    return np.where(x[:, 2] > 1e-6, d, 1e6)  # a point turned behind the camera: not explained


def _kabsch(f: float, p1: np.ndarray, p2: np.ndarray, centre) -> np.ndarray:
    """The rotation R (x2 ∝ R x1) that best aligns the bearing vectors of p1 and p2 under K(f)."""
    b1 = np.c_[_normalised(p1, f, centre), np.ones(len(p1))]
    b2 = np.c_[_normalised(p2, f, centre), np.ones(len(p2))]
    b1 /= np.linalg.norm(b1, axis=1, keepdims=True)
    b2 /= np.linalg.norm(b2, axis=1, keepdims=True)
    U, _, Vt = np.linalg.svd(b2.T @ b1)
    return U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt


def _homography_inliers(m: Matches) -> np.ndarray:
    """Inliers (transfer error <= ROTATION_INLIER_PX) of COLMAP's homography (LO-RANSAC) of the matches."""
    import pycolmap

    opts = pycolmap.RANSACOptions()
    opts.max_error = ROTATION_INLIER_PX
    opts.confidence = CONFIDENCE
    opts.random_seed = 0
    est = pycolmap.estimate_homography_matrix(np.ascontiguousarray(m.p1), np.ascontiguousarray(m.p2), opts)
    if est is None:
        return np.zeros(len(m), bool)
    return np.asarray(est["inlier_mask"], bool).ravel()


def _refine_rotation(
    f0: float, rotations: list, sets: list, centre, lo: float, hi: float, fixed: bool = False
):
    """Rotation-only model: f (shared, within [lo, hi]) and every pair's R minimising the robust transfer
    error (soft-L1, scale INLIER_PX) of `sets`; (f, [R], cost), or (cost, [R]) at f0 when `fixed`."""
    from scipy.optimize import least_squares

    def unpack(p: np.ndarray):
        return math.exp(p[0]), [_rodrigues(p[1 + 3 * k : 4 + 3 * k]) @ R0 for k, R0 in enumerate(rotations)]

    def residuals(p: np.ndarray) -> np.ndarray:
        f, rs = unpack(p)
        return np.concatenate([_transfer_px(f, R, a, b, centre) for R, (a, b) in zip(rs, sets, strict=True)])

    if fixed:
        res = least_squares(
            lambda q: residuals(np.r_[math.log(f0), q]), np.zeros(3 * len(rotations)), loss="soft_l1",
            f_scale=INLIER_PX, method="trf", x_scale=1e-2, max_nfev=100,
        )  # fmt: skip
        return float(res.cost), unpack(np.r_[math.log(f0), res.x])[1]
    x0 = np.r_[math.log(f0), np.zeros(3 * len(rotations))]
    lower, upper = np.full_like(x0, -np.inf), np.full_like(x0, np.inf)
    lower[0], upper[0] = math.log(lo), math.log(hi)
    x0[0] = min(max(x0[0], lower[0] + 1e-9), upper[0] - 1e-9)
    res = least_squares(residuals, x0, bounds=(lower, upper), loss="soft_l1", f_scale=INLIER_PX, method="trf",
                        x_scale=np.r_[0.05, np.full(3 * len(rotations), 1e-2)], max_nfev=200)  # fmt: skip
    f, rs = unpack(res.x)
    return f, rs, float(res.cost)


@dataclass
class _Rotation:
    focal_px: float
    inliers: int  # matches within ROTATION_INLIER_PX of the rotation-only model at focal_px (all pairs)
    rise: float  # relative rise of its cost at f / PROFILE_RATIO or f x PROFILE_RATIO
    at_bound: bool


def _rotation_focal(pairs: list[Matches], grid: np.ndarray, centre) -> _Rotation | None:
    """The rotation-only explanation of the pairs (a camera that turned about its centre: x2 ∝ K R K⁻¹ x1,
    Hartley's self-calibration of a rotating camera): f from a 1-D search (rotation by Kabsch on the
    homography's inliers at every grid f, counting the matches within ROTATION_INLIER_PX), then refined
    with every R; None when no pair has a homography."""
    support = [_homography_inliers(m) for m in pairs]
    sets = [(m.p1[k], m.p2[k]) for m, k in zip(pairs, support, strict=True) if k.sum() >= 4]
    if not sets:
        return None

    def count(f: float) -> int:
        return sum(int((_transfer_px(f, _kabsch(f, a, b, centre), a, b, centre) <= ROTATION_INLIER_PX).sum())
                   for a, b in sets)  # fmt: skip

    f = float(grid[int(np.argmax([count(float(g)) for g in grid]))])
    rotations = [_kabsch(f, a, b, centre) for a, b in sets]
    f, rotations, _ = _refine_rotation(f, rotations, sets, centre, grid[0], grid[-1])
    used = [m for m, k in zip(pairs, support, strict=True) if k.sum() >= 4]
    # re-select the inliers at the refined model (all matches), refine once more
    sets = []
    for m, R in zip(used, rotations, strict=True):
        keep = _transfer_px(f, R, m.p1, m.p2, centre) <= ROTATION_INLIER_PX
        sets.append((m.p1[keep], m.p2[keep]))
    f, rotations, _ = _refine_rotation(f, rotations, sets, centre, grid[0], grid[-1])
    inliers = sum(int((_transfer_px(f, R, m.p1, m.p2, centre) <= ROTATION_INLIER_PX).sum())
                  for m, R in zip(used, rotations, strict=True))  # fmt: skip
    cost, rotations = _refine_rotation(f, rotations, sets, centre, 0, 0, fixed=True)
    side = min(_refine_rotation(f * r, rotations, sets, centre, 0, 0, fixed=True)[0]
               for r in (1 / PROFILE_RATIO, PROFILE_RATIO))  # fmt: skip
    at_bound = f <= grid[0] * 1.001 or f >= grid[-1] / 1.001
    return _Rotation(f, inliers, (side - cost) / max(cost, 1e-9), at_bound)


def _strided(m: Matches, n: int) -> Matches:
    if len(m) <= n:
        return m
    idx = np.linspace(0, len(m) - 1, n).round().astype(int)
    return Matches(m.p1[idx], m.p2[idx], m.keypoints)


def focal_grid(long_side: float) -> np.ndarray:
    """The focal lengths (pixels) of the 1-D search for images with this long side."""
    return long_side * np.geomspace(MIN_FOCAL_FACTOR, MAX_FOCAL_FACTOR, GRID_STEPS)


def estimate_focal(matches: Sequence[Matches], size: tuple[int, int], centre: tuple[float, float],
                   prior_focal: float | None = None) -> FocalEstimate:  # fmt: skip
    """The shared focal length (pixels) of views of `size` (W, H) and principal point `centre`, from the
    matches of one or more pairs among them (pixel coordinates of the images as used); `prior_focal` (pixels;
    None: `inputs.photo.prior_focal_px`, a 26 mm-equivalent camera) is what the views have without it."""
    if prior_focal is None:
        from plana3r_core.inputs.photo import prior_focal_px

        prior_focal = prior_focal_px(*size)
    est, seed = _direct(matches, size, centre)
    if est.reliable or seed is None:  # determined by the matches, or nothing to combine the prior with
        return est
    return _with_prior(est, seed, max(size), centre, float(prior_focal))


def _direct(matches: Sequence[Matches], size: tuple[int, int], centre: tuple[float, float]):
    """Steps 1-3 of the module docstring: (estimate, seed) where seed = (pairs, f, [(R, t)]) at the best grid
    focal length for the profile of step 4, or None (too few matches / inliers, or the rotation-only model
    explains the pairs: step 4 does not apply)."""
    import cv2

    cv2.setRNGSeed(0)
    seed = None
    pairs = [m for m in matches if len(m) >= 8]
    total = sum(len(m) for m in matches)
    est = FocalEstimate(False, "", matches=total, pairs=len(pairs))
    if total < MIN_MATCHES or not pairs:
        est.reason = f"too few matches ({total} < {MIN_MATCHES})"
        return est, seed
    grid = focal_grid(max(size))
    search = [_strided(m, MAX_SEARCH_MATCHES) for m in pairs]
    counts = np.zeros(len(grid))
    for i, f in enumerate(grid):
        counts[i] = sum(int(_inliers(m, f, centre)[0].sum()) for m in search)
    est.curve = [(float(f), int(c)) for f, c in zip(grid, counts, strict=True)]
    smooth = np.convolve(np.r_[counts[0], counts, counts[-1]], np.ones(3) / 3, mode="valid")
    best = int(np.argmax(smooth))
    f_grid = float(grid[best])
    est.grid_focal_px = f_grid
    # the inliers and poses at the best focal length (the raw count's best of the 3 neighbours)
    j = best + int(np.argmax(counts[max(best - 1, 0) : best + 2])) - (1 if best > 0 else 0)
    found = [_inliers(m, float(grid[j]), centre) for m in pairs]
    masks = [mask for mask, _ in found]
    est.inliers = int(sum(mask.sum() for mask in masks))
    if est.inliers < MIN_INLIERS:
        est.reason = f"too few inliers at the best focal length ({est.inliers} < {MIN_INLIERS})"
        return est, seed
    fj = float(grid[j])
    seeded = [(m, _pose(E, m, mask, fj, centre)) for m, (mask, E) in zip(pairs, found, strict=True)
              if E is not None and mask.sum() >= 8]  # fmt: skip
    if seeded:
        seed = ([m for m, _ in seeded], fj, [rt for _, rt in seeded])
    rot = _rotation_focal(pairs, grid, centre)
    if rot is not None and rot.inliers >= ROTATION_SHARE * est.inliers:
        return _from_rotation(est, rot), None
    if best in (0, len(grid) - 1):
        est.reason = (
            f"the inliers peak at the bound of the search ({f_grid:.0f} px; searched "
            f"{grid[0]:.0f}-{grid[-1]:.0f} px)"
        )
        return est, seed
    side = np.interp(np.log([f_grid / FLAT_RATIO, f_grid * FLAT_RATIO]), np.log(grid), smooth)
    if side.min() > FLAT_FRACTION * smooth[best]:
        est.reason = (
            f"flat inlier curve: {side.min():.0f} inliers at f/{FLAT_RATIO} or f x {FLAT_RATIO} against "
            f"{smooth[best]:.0f} at {f_grid:.0f} px (the focal length is not determined)"
        )
        return est, seed
    poses, sets, parallax, used = [], [], [], []
    for m, (mask, E) in zip(pairs, found, strict=True):
        if E is None or mask.sum() < 8:
            continue
        used.append(m)
        R, t = _pose(E, m, mask, fj, centre)
        poses.append((R, t))
        sets.append((m.p1[mask], m.p2[mask]))
        parallax.append(_parallax_px(R, m, mask, fj, centre))
    if not poses or max(parallax) < MIN_PARALLAX_PX:
        est.reason = (
            f"too little parallax ({max(parallax, default=0.0):.1f} px < {MIN_PARALLAX_PX}: the camera only "
            "turned, the focal length is not determined by the matches)"
        )
        return est, seed
    lo = max(grid[0], f_grid / REFINE_RANGE)
    hi = min(grid[-1], f_grid * REFINE_RANGE)
    f = fj
    # the inliers at a grid f favour that f: each round re-selects them at the previous round's model
    for _ in range(REFINE_ROUNDS):
        f, poses, sd = _refine(f, poses, sets, centre, lo, hi)
        sets = []
        for m, (R, t) in zip(used, poses, strict=True):
            keep = np.abs(sampson_px(_skew(t) @ R, m.p1, m.p2, f, centre)) <= REFINE_INLIER_PX
            sets.append((m.p1[keep], m.p2[keep]))
    est.focal_px = f
    est.log_sd = sd
    # the profile of the robust cost over f (the same matches, (R, t) re-fitted at each f)
    cost, poses = _refine(f, poses, sets, centre, lo, hi, fixed=True)
    side = min(
        _refine(f * r, poses, sets, centre, lo, hi, fixed=True)[0] for r in (1 / PROFILE_RATIO, PROFILE_RATIO)
    )
    est.profile_rise = (side - cost) / max(cost, 1e-9)
    if f <= lo * 1.001 or f >= hi / 1.001:
        est.reason = f"the refinement went to its bound ({f:.0f} px from {fj:.0f} px)"
        return est, seed
    if not est.profile_rise >= MIN_PROFILE_RISE:
        est.reason = (
            f"flat cost profile ({f:.0f} px): the robust Sampson cost at f/{PROFILE_RATIO} or f x "
            f"{PROFILE_RATIO} is only {100 * est.profile_rise:.0f} % above (< {100 * MIN_PROFILE_RISE:.0f} %)"
        )
        return est, seed
    if not sd <= MAX_LOG_SD:
        est.reason = (
            f"focal length poorly determined ({f:.0f} px, standard error {100 * sd:.0f} % > "
            f"{100 * MAX_LOG_SD:.0f} %)"
        )
        return est, seed
    est.reliable = True
    est.reason = (
        f"{est.inliers} inliers at {f_grid:.0f} px, refined to {f:.0f} px (standard error {100 * sd:.1f} %)"
    )
    return est, seed


def _from_rotation(est: FocalEstimate, rot: _Rotation) -> FocalEstimate:
    """The estimate of pairs that the rotation-only model explains (the essential matrix is degenerate
    there): its focal length when the matches determine it."""
    est.focal_px = rot.focal_px
    est.profile_rise = rot.rise
    what = (
        f"the camera turned about its centre ({rot.inliers} matches fit a rotation at {rot.focal_px:.0f} px, "
        f"{est.inliers} the essential matrix)"
    )
    if rot.at_bound:
        est.reason = f"{what}, but the focal length went to the bound of the search"
    elif not rot.rise >= MIN_ROTATION_RISE:
        est.reason = (
            f"{what}, but the rotation does not determine the focal length (its cost at f/{PROFILE_RATIO} or "
            f"f x {PROFILE_RATIO} is only {100 * rot.rise:.0f} % above; e.g. a turn about the optical axis)"
        )
    else:
        est.reliable = True
        est.reason = f"{what}; cost {100 * rot.rise:.0f} % higher at f/{PROFILE_RATIO} or f x {PROFILE_RATIO}"
    return est


def _with_prior(est: FocalEstimate, seed, long_side: float, centre, prior_focal: float) -> FocalEstimate:
    """Step 4: the matches' cost profile over ln f combined with the prior (MAP), where steps 1-3 found the
    focal length not determined by the matches alone."""
    pairs, f0, poses = seed
    sets = [(m.p1, m.p2) for m in (_strided(m, MAX_SEARCH_MATCHES) for m in pairs)]
    grid = long_side * np.geomspace(MIN_FOCAL_FACTOR, MAX_FOCAL_FACTOR, PROFILE_STEPS)
    start = int(np.argmin(np.abs(np.log(grid / f0))))
    cost = np.zeros(len(grid))
    cost[start], at_start = _refine(float(grid[start]), poses, sets, centre, 0, 0, fixed=True, loss="cauchy")
    for steps in (range(start + 1, len(grid)), range(start - 1, -1, -1)):  # continuation from the seed
        rts = at_start
        for i in steps:
            cost[i], rts = _refine(float(grid[i]), rts, sets, centre, 0, 0, fixed=True, loss="cauchy")
    nll = cost - cost.min() + np.log(grid / prior_focal) ** 2 / (2 * PRIOR_LOG_SD**2)
    i = int(np.argmin(nll))
    step = math.log(grid[1] / grid[0])
    shift = 0.0
    if 0 < i < len(grid) - 1:  # the parabola through the three values around the minimum
        curv = nll[i - 1] - 2 * nll[i] + nll[i + 1]
        shift = 0.5 * (nll[i - 1] - nll[i + 1]) / curv if curv > 0 else 0.0
    f = float(grid[i] * math.exp(shift * step))
    f_matches = float(grid[int(np.argmin(cost))])
    est.reliable, est.focal_px = True, f
    est.reason = (
        f"{f:.0f} px: the matches' cost profile (its minimum {f_matches:.0f} px) with the prior "
        f"{prior_focal:.0f} px x/÷ {math.exp(PRIOR_LOG_SD):.1f}; alone the matches do not determine it "
        f"({est.reason})"
    )
    return est
