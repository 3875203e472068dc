"""N views (N > 2), one solution: tracks across the pairs, COLMAP's bundle adjustment, one metric scale.

    sol = bundle_adjust(pairs, T_1_from, Ks, sizes, depths)
    sol.T_1_from            # [N] [4, 4] camera k -> camera 1, metres (None when BA was not possible)
    sol.status, sol.reason  # "adjusted" | "chained", and why

Method (thresholds are the module constants; docs/twoview.md, "N views"):

1. **Tracks.** Every adjacent pair (a, b) whose pose came from the matches hands over its triangulated inlier
   matches (`PairGeometry.pixels_1`, `pixels_2`, `points_1`). The same SIFT keypoint of view b appears, with
   the same coordinates, in pair (a, b) and in pair (b, c) (each image is detected deterministically), so
   observations with the same pixel (to `KEY_DECIMALS`) in the same view are one node; connected nodes form a
   track. A track that sees one view at two different pixels is dropped (a wrong match somewhere). Where an
   interior view b has fewer than `MIN_LINK_TRACKS` tracks over b-1, b, b+1, the non-adjacent "skip pair"
   (b-1, b+1) is matched too (`skip_pair`: same matcher, matches checked against the chained pose).
2. **Start.** The chained poses, and per track the mean of its pairs' metric points carried into camera 1.
3. **Bundle adjustment** (`pycolmap.create_default_bundle_adjuster`, Ceres): PINHOLE cameras from the K in
   use, fixed; camera 1's pose fixed, plus one translation coordinate of a second camera
   (`BundleAdjustmentGauge.TWO_CAMS_FROM_WORLD`: the scale gauge); soft-L1 loss of scale `LOSS_PX`.
   Observations farther than `MAX_REPROJ_PX` from their point after the first solve are removed and the
   problem solved again.
4. **One metric scale** for the scene: per observation, the network's depth in that view at its pixel over
   the adjusted point's depth; the median of the log ratios (all views together), its spread the normalised
   median absolute deviation, the confidence exp(-spread / `scale.SPREAD_REF`) as for one pair. Poses'
   translations and points are multiplied by it. Fewer than `scale.MIN_POINTS` ratios: the adjusted scale
   (the chain's) is kept and the reason says so.

Not possible (the caller keeps the chained poses, `status` "chained"): a pair whose pose did not come from
the matches (its views are tied by nothing but the network), fewer than `MIN_TRACKS` tracks over two or more
views, a view with fewer than `MIN_VIEW_TRACKS` tracks, an interior view b with fewer than `MIN_LINK_TRACKS`
tracks over views b-1, b, b+1 (the only thing that ties the scales of pairs (b-1, b) and (b, b+1): without
them the adjustment's scale along the chain is free and can run away), or a solve that fails or diverges
(a mean error above `MAX_REPROJ_PX`, or points behind a camera).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from plana3r_core.twoview.pose import SOURCE_MATCHES
from plana3r_core.twoview.scale import MIN_POINTS, SPREAD_REF, DepthMap

KEY_DECIMALS = 2  # pixel coordinates rounded to 0.01 px identify one keypoint of one view
MIN_TRACKS = 30  # tracks over >= 2 views needed to adjust
MIN_VIEW_TRACKS = 15  # tracks every view must see
MIN_LINK_TRACKS = 2  # tracks over (b-1, b, b+1) that tie the scales of pairs (b-1, b) and (b, b+1)
SKIP_MAX_PX = (
    2.0  # a skip pair's (b-1, b+1) match is kept when its Sampson error on the chained pose is below
)
LOSS_PX = 1.0  # soft-L1 loss scale (pixels)
MAX_REPROJ_PX = 4.0  # observations farther than this after the first solve are removed
MAX_ITERATIONS = 100  # Ceres iterations per solve

STATUS_ADJUSTED = "adjusted"
STATUS_CHAINED = "chained"


@dataclass
class PairTracks:
    """One pair's contribution: its views and its triangulated inliers."""

    a: int
    b: int
    pixels_a: np.ndarray  # [M, 2] uploaded pixels in view a
    pixels_b: np.ndarray  # [M, 2] in view b
    points_a: np.ndarray  # [M, 3] metric points in camera a (the pair's own scale)


@dataclass
class Track:
    views: np.ndarray  # [L] view indices (distinct, sorted)
    pixels: np.ndarray  # [L, 2]
    start: np.ndarray  # [3] starting point in camera 1's frame


@dataclass
class BundleSolution:
    """What the N-view step decided (see `summary` for result.json)."""

    status: str  # STATUS_ADJUSTED or STATUS_CHAINED
    reason: str
    T_1_from: list[np.ndarray] | None = None  # adjusted, metric poses (STATUS_ADJUSTED)
    tracks: int = 0  # tracks over >= 2 views (after outlier removal when adjusted)
    track_count: list[int] = field(default_factory=list)  # per view: tracks it sees
    reprojection_error_px: list[float] = field(default_factory=list)  # per view: mean, after adjustment
    initial_error_px: float | None = None  # mean over all observations, chained poses
    final_error_px: float | None = None  # ... adjusted
    scale: float | None = None  # factor applied to the adjusted scene (network depth / adjusted depth)
    scale_confidence: float | None = None
    scale_points: int = 0
    track_list: list[Track] = field(
        default_factory=list
    )  # adjusted tracks, `start` = metric point in camera 1

    def summary(self) -> dict:
        """JSON-friendly scene-level fields for result.json (result_schema.BundleSummary)."""
        return {
            "status": self.status,
            "reason": self.reason,
            "tracks": self.tracks,
            "initial_reprojection_error_px": self.initial_error_px,
            "reprojection_error_px": self.final_error_px,
            "scale_factor": self.scale,
            "scale_confidence": self.scale_confidence,
            "scale_points": self.scale_points,
        }


def pair_tracks(pairs: list[tuple[int, int]], geos: list) -> tuple[list[PairTracks], str | None]:
    """The pairs' triangulated inliers, or (partial list, reason) when a pair has none to give."""
    out = []
    for (a, b), g in zip(pairs, geos, strict=True):
        if g.pose_source != SOURCE_MATCHES:
            return out, f"pair ({a}, {b}) has its pose from {g.pose_source!r}: no tracks tie its views"
        if g.points_1 is None or len(g.points_1) == 0:
            return out, f"pair ({a}, {b}) has no triangulated matches"
        out.append(PairTracks(a, b, g.pixels_1, g.pixels_2, g.points_1))
    return out, None


def skip_pair(image_a, image_c, K_a, K_c, T_1_from_a, T_1_from_c, a: int, c: int) -> PairTracks | None:
    """Matches between two non-adjacent views a, c (a "skip pair"), checked against the chained poses.

    The same SIFT matcher as the pairs (`match.match_images`, so the keypoints coincide with the pairs');
    a match is kept when its Sampson error under the chained relative pose is below `SKIP_MAX_PX` and its
    triangulated point (same pose, metric) lies in front of both cameras at an angle of at least
    `scale.MIN_POINT_ANGLE_DEG`."""
    from plana3r_core.twoview.match import match_images
    from plana3r_core.twoview.pose import bearings
    from plana3r_core.twoview.scale import MIN_POINT_ANGLE_DEG, triangulate

    m = match_images(image_a, image_c)
    if len(m) == 0:
        return None
    T = np.linalg.inv(np.asarray(T_1_from_c, np.float64)) @ np.asarray(T_1_from_a, np.float64)
    R, t = T[:3, :3], T[:3, 3]
    x1, x2 = bearings(m.p1, K_a), bearings(m.p2, K_c)
    E = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]]) @ R
    Ex1, Etx2 = x1 @ E.T, x2 @ E
    den = Ex1[:, 0] ** 2 + Ex1[:, 1] ** 2 + Etx2[:, 0] ** 2 + Etx2[:, 1] ** 2
    err = np.abs(np.einsum("ij,ij->i", x2, Ex1)) / np.sqrt(np.maximum(den, 1e-18))
    err_px = err * 0.5 * (float(K_a[0, 0]) + float(K_c[0, 0]))
    X1, z1, z2, ang = triangulate(R, t, x1, x2)
    keep = (err_px < SKIP_MAX_PX) & (z1 > 0) & (z2 > 0) & (ang >= MIN_POINT_ANGLE_DEG)
    return PairTracks(a, c, m.p1[keep], m.p2[keep], X1[keep]) if keep.any() else None


def _weak_links(tracks: list[Track], n: int) -> list[tuple[int, int]]:
    """(b, tracks over b-1, b, b+1) for every interior view b with fewer than MIN_LINK_TRACKS of them."""
    out = []
    for b in range(1, n - 1):
        links = sum(1 for t in tracks if np.isin([b - 1, b, b + 1], t.views).all())
        if links < MIN_LINK_TRACKS:
            out.append((b, links))
    return out


def build_tracks(pts: list[PairTracks], T_1_from: list[np.ndarray]) -> list[Track]:
    """Connected observations (same view, same pixel) across the pairs; one track per component."""
    scale = 10.0**KEY_DECIMALS
    node_of: dict[tuple[int, int, int], int] = {}
    node_px: list[np.ndarray] = []
    node_view: list[int] = []
    parent: list[int] = []
    starts: dict[int, list[np.ndarray]] = {}

    def node(view: int, p: np.ndarray) -> int:
        key = (view, round(float(p[0]) * scale), round(float(p[1]) * scale))
        i = node_of.get(key)
        if i is None:
            i = node_of[key] = len(parent)
            parent.append(i)
            node_px.append(p)
            node_view.append(view)
        return i

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for pt in pts:
        X1 = pt.points_a @ T_1_from[pt.a][:3, :3].T + T_1_from[pt.a][:3, 3]
        for pa, pb, X in zip(pt.pixels_a, pt.pixels_b, X1, strict=True):
            i, j = find(node(pt.a, pa)), find(node(pt.b, pb))
            if i != j:
                parent[j] = i
            starts.setdefault(i, []).append(X)
            if j in starts and j != i:
                starts[i].extend(starts.pop(j))
    comps: dict[int, list[int]] = {}
    for i in range(len(parent)):
        comps.setdefault(find(i), []).append(i)
    tracks = []
    for root in sorted(comps):
        members = comps[root]
        views = [node_view[i] for i in members]
        if len(set(views)) != len(views) or len(views) < 2:  # one view seen at two pixels: a wrong link
            continue
        order = np.argsort(views)
        Xs = [X for i in members for X in starts.get(i, [])]
        tracks.append(
            Track(
                np.asarray(views)[order],
                np.asarray([node_px[members[k]] for k in order], np.float64),
                np.mean(Xs, axis=0),
            )
        )
    return tracks


def _flat(tracks: list[Track]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """All observations: (track index [O], view [O], pixel [O, 2])."""
    ti = np.concatenate([np.full(len(t.views), i) for i, t in enumerate(tracks)]).astype(np.int64)
    return (
        ti,
        np.concatenate([t.views for t in tracks]).astype(np.int64),
        np.concatenate([t.pixels for t in tracks]),
    )


def _camera_coords(X: np.ndarray, ti: np.ndarray, views: np.ndarray, T_cam_from_1) -> np.ndarray:
    T = np.stack(T_cam_from_1)[views]  # [O, 4, 4]
    return np.einsum("oij,oj->oi", T[:, :3, :3], X[ti]) + T[:, :3, 3]


def _errors(tracks: list[Track], X: np.ndarray, T_cam_from_1: list[np.ndarray], Ks) -> list[np.ndarray]:
    """Per track: reprojection error of each observation (pixels; inf behind the camera)."""
    ti, views, px = _flat(tracks)
    Xc = _camera_coords(X, ti, views, T_cam_from_1)
    uv = np.einsum("oij,oj->oi", np.stack([np.asarray(K, np.float64) for K in Ks])[views], Xc)
    z = Xc[:, 2]
    e = np.linalg.norm(uv[:, :2] / np.where(np.abs(z) > 1e-12, z, 1e-12)[:, None] - px, axis=1)
    e[z <= 0] = math.inf
    return np.split(e, np.cumsum([len(t.views) for t in tracks])[:-1])


def adjustment_options(loss_px: float = LOSS_PX, max_iterations: int = MAX_ITERATIONS):
    """pycolmap.BundleAdjustmentOptions of this project: intrinsics fixed, soft-L1 loss of scale `loss_px`
    (pixels), `max_iterations` Ceres iterations, one thread, quiet."""
    import pycolmap

    options = pycolmap.BundleAdjustmentOptions()
    options.refine_focal_length = False
    options.refine_principal_point = False
    options.refine_extra_params = False
    options.print_summary = False
    options.ceres.loss_function_type = pycolmap.LossFunctionType.SOFT_L1
    options.ceres.loss_function_scale = loss_px
    options.ceres.solver_options.max_num_iterations = max_iterations
    options.ceres.solver_options.num_threads = 1
    return options


def _solve(tracks: list[Track], X: np.ndarray, T_cam_from_1: list[np.ndarray], Ks, sizes):
    """One pycolmap bundle adjustment; returns (T_cam_from_1, X) adjusted, or None when it failed."""
    import pycolmap

    n = len(T_cam_from_1)
    rec = pycolmap.Reconstruction()
    obs: list[list[tuple[int, np.ndarray]]] = [[] for _ in range(n)]  # per view: (track idx, pixel)
    for ti, t in enumerate(tracks):
        for k, px in zip(t.views, t.pixels, strict=True):
            obs[k].append((ti, px))
    point2d_idx: dict[tuple[int, int], int] = {}
    for k in range(n):
        K = np.asarray(Ks[k], np.float64)
        w, h = sizes[k]
        rec.add_camera_with_trivial_rig(
            pycolmap.Camera(model="PINHOLE", width=int(w), height=int(h),
                            params=[K[0, 0], K[1, 1], K[0, 2], K[1, 2]], camera_id=k + 1)
        )  # fmt: skip
        kp = np.array([px for _, px in obs[k]], np.float64).reshape(-1, 2)
        for j, (ti, _) in enumerate(obs[k]):
            point2d_idx[(ti, k)] = j
        image = pycolmap.Image(name=f"view{k}", keypoints=kp, camera_id=k + 1, image_id=k + 1)
        rec.add_image_with_trivial_frame(image, pycolmap.Rigid3d(np.asarray(T_cam_from_1[k])[:3, :4]))
    ids = []
    for ti, t in enumerate(tracks):
        track = pycolmap.Track()
        for k in t.views:
            track.add_element(int(k) + 1, point2d_idx[(ti, int(k))])
        ids.append(rec.add_point3D(np.asarray(X[ti], np.float64), track))
    options = adjustment_options()
    config = pycolmap.BundleAdjustmentConfig()
    for k in range(n):
        config.add_image(k + 1)
        config.set_constant_cam_intrinsics(k + 1)
    config.set_constant_rig_from_world_pose(rec.image(1).frame_id)  # camera 1 is the world frame
    config.fix_gauge(pycolmap.BundleAdjustmentGauge.TWO_CAMS_FROM_WORLD)  # + the scale
    level = pycolmap.logging.minloglevel  # Ceres' per-step warnings (a damped step retried) are not errors
    pycolmap.logging.minloglevel = 2
    try:
        summary = pycolmap.create_default_bundle_adjuster(options, config, rec).solve()
    finally:
        pycolmap.logging.minloglevel = level
    if summary.termination_type == pycolmap.BundleAdjustmentTerminationType.FAILURE:
        return None
    T_out = []
    for k in range(n):
        T = np.eye(4)
        T[:3, :4] = rec.image(k + 1).cam_from_world().matrix()
        T_out.append(T)
    X_out = np.array([rec.point3D(i).xyz for i in ids], np.float64).reshape(-1, 3)
    if not (np.isfinite(X_out).all() and all(np.isfinite(T).all() for T in T_out)):
        return None
    return T_out, X_out


def _scene_scale(tracks: list[Track], X: np.ndarray, T_cam_from_1, depths: list[DepthMap | None]):
    ti, views, px = _flat(tracks)
    z = _camera_coords(X, ti, views, T_cam_from_1)[:, 2]
    d = np.zeros(len(ti))
    for k, dm in enumerate(depths):
        if dm is not None and np.any(views == k):
            d[views == k] = dm.sample(px[views == k])
    ok = (d > 0) & (z > 0)
    if int(ok.sum()) < MIN_POINTS:
        return None, 0.0, int(ok.sum())
    lr = np.log(d[ok] / z[ok])
    med = float(np.median(lr))
    spread = float(1.4826 * np.median(np.abs(lr - med)))
    return float(np.exp(med)), float(np.exp(-spread / SPREAD_REF)), int(ok.sum())


def bundle_adjust(
    pairs: list[tuple[int, int]],
    geos: list,
    T_1_from: list[np.ndarray],
    Ks: list[np.ndarray],
    sizes: list[tuple[int, int]],
    depths: list[DepthMap | None],
    skip_pairs: Callable[[int, int], PairTracks | None] | None = None,
) -> BundleSolution:
    """Adjust the chained poses T_1_from (camera k -> camera 1) of N views over the adjacent pairs' tracks.

    geos: the pairs' `PairGeometry`; Ks, sizes (W, H): uploaded pixels; depths: the network's depth per view
    (for the one metric scale; None entries are skipped); skip_pairs(b - 1, b + 1): the checked matches of a
    skip pair (`skip_pair`), asked for only where the pairs alone leave a view's link weak."""
    n = len(T_1_from)
    pts, why = pair_tracks(pairs, geos)
    if why is not None:
        return BundleSolution(STATUS_CHAINED, why)
    T_1_from = [np.asarray(T, np.float64) for T in T_1_from]
    tracks = build_tracks(pts, T_1_from)
    counts = (
        np.bincount(np.concatenate([t.views for t in tracks]).astype(np.int64), minlength=n)
        if tracks
        else np.zeros(n, int)
    )
    if len(tracks) < MIN_TRACKS:
        return BundleSolution(STATUS_CHAINED, f"{len(tracks)} tracks (< {MIN_TRACKS})", tracks=len(tracks),
                              track_count=counts.tolist())  # fmt: skip
    if counts.min() < MIN_VIEW_TRACKS:
        k = int(np.argmin(counts))
        return BundleSolution(STATUS_CHAINED, f"view {k} sees {int(counts[k])} tracks (< {MIN_VIEW_TRACKS})",
                              tracks=len(tracks), track_count=counts.tolist())  # fmt: skip
    # without 3-view tracks the two pairs' relative scale is free (a gauge): match the skip pair (b-1, b+1)
    weak, skipped = _weak_links(tracks, n), 0
    if weak and skip_pairs is not None:
        for b, _ in weak:
            extra = skip_pairs(b - 1, b + 1)
            if extra is not None:
                pts.append(extra)
                skipped += 1
        tracks = build_tracks(pts, T_1_from)
        counts = np.bincount(np.concatenate([t.views for t in tracks]).astype(np.int64), minlength=n)
        weak = _weak_links(tracks, n)
    if weak:
        b, links = weak[0]
        return BundleSolution(STATUS_CHAINED, f"{links} tracks over views {b - 1}, {b}, {b + 1} "
                              f"(< {MIN_LINK_TRACKS}): nothing ties the scales of their two pairs",
                              tracks=len(tracks), track_count=counts.tolist())  # fmt: skip
    T_cam = [np.linalg.inv(T) for T in T_1_from]
    X = np.stack([t.start for t in tracks])
    initial = float(np.mean(np.concatenate(_errors(tracks, X, T_cam, Ks))))
    solved = _solve(tracks, X, T_cam, Ks, sizes)
    if solved is None:
        return BundleSolution(STATUS_CHAINED, "bundle adjustment failed", tracks=len(tracks))
    T_cam, X = solved
    # outliers: drop the far observations, keep tracks with >= 2 views, solve again
    kept = []
    for t, x, e in zip(tracks, X, _errors(tracks, X, T_cam, Ks), strict=True):
        ok = e <= MAX_REPROJ_PX
        if ok.sum() >= 2:
            kept.append(Track(t.views[ok], t.pixels[ok], x))
    counts = (
        np.bincount(np.concatenate([t.views for t in kept]).astype(np.int64), minlength=n)
        if kept
        else np.zeros(n, int)
    )
    if len(kept) < MIN_TRACKS or counts.min() < MIN_VIEW_TRACKS:
        return BundleSolution(STATUS_CHAINED, "too few tracks left after removing the outliers",
                              tracks=len(kept), track_count=counts.tolist())  # fmt: skip
    if len(kept) < len(tracks) or any(
        len(a.views) < len(b.views) for a, b in zip(kept, tracks, strict=False)
    ):
        solved = _solve(kept, np.stack([t.start for t in kept]), T_cam, Ks, sizes)
        if solved is None:
            return BundleSolution(STATUS_CHAINED, "bundle adjustment failed", tracks=len(kept))
        T_cam, X = solved
    tracks = kept
    errs = _errors(tracks, X, T_cam, Ks)
    per_view = [[] for _ in range(n)]
    for t, e in zip(tracks, errs, strict=True):
        for k, ek in zip(t.views, e, strict=True):
            per_view[k].append(ek)
    final = float(np.mean(np.concatenate(errs)))
    if not np.isfinite(final) or final > MAX_REPROJ_PX:  # points behind a camera: the solve ran away
        return BundleSolution(STATUS_CHAINED, f"the adjustment diverged (mean error {final:.3g} px)",
                              tracks=len(tracks), track_count=counts.tolist())  # fmt: skip
    s, conf, npts = _scene_scale(tracks, X, T_cam, depths)
    reason = f"{len(tracks)} tracks over {n} views" + (f", {skipped} skip pairs matched" if skipped else "")
    if s is None:
        s, conf = 1.0, 0.0
        reason += f"; no metric scale ({npts} depth ratios < {MIN_POINTS}): the chain's scale is kept"
    T_out = []
    for T in T_cam:
        T1 = np.linalg.inv(T)
        T1[:3, 3] *= s
        T_out.append(T1)
    adjusted = [Track(t.views, t.pixels, x * s) for t, x in zip(tracks, X, strict=True)]
    return BundleSolution(
        STATUS_ADJUSTED, reason, T_out, len(tracks), counts.tolist(),
        [float(np.mean(e)) for e in per_view], initial, final, s, conf, npts, adjusted,
    )  # fmt: skip


def adjusted_pair(sol: BundleSolution, a: int, b: int, geo):
    """Pair (a, b)'s `PairGeometry` on the adjusted solution: its pose, and as its triangulated points the
    adjusted tracks seen by both views (points in camera a, pixels in a and in b)."""
    import dataclasses

    T_a_from_1 = np.linalg.inv(sol.T_1_from[a])
    X, pa, pb = [], [], []
    for t in sol.track_list:
        ia, ib = np.flatnonzero(t.views == a), np.flatnonzero(t.views == b)
        if len(ia) and len(ib):
            X.append(T_a_from_1[:3, :3] @ t.start + T_a_from_1[:3, 3])
            pa.append(t.pixels[ia[0]])
            pb.append(t.pixels[ib[0]])
    return dataclasses.replace(
        geo, T_1_from_2=T_a_from_1 @ sol.T_1_from[b], points_1=np.asarray(X, np.float64).reshape(-1, 3),
        pixels_1=np.asarray(pa, np.float64).reshape(-1, 2), pixels_2=np.asarray(pb).reshape(-1, 2),
    )  # fmt: skip
