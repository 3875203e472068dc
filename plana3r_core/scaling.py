"""The scene's metric scale: the network's own, or one the user knows (`options.scale`, docs/api.md).

The pipeline's `_scale` step (after `_twoview`, before `_refine`) asks `scene_scale` for a `SceneScale` and
applies it with `rescale`: one factor per adjacent pair multiplies that pair's translation and the
primitives of the view the pair brings in (pair 1-2 also view 1's), so the poses, the primitives and
everything drawn from them afterwards (depth maps, plane offsets, the GLB) follow one scale.  A poses hint
also replaces every pair's relative pose by the device's.

Hints (each gives `factor` = hint / the network's value of the same quantity):

* `baseline_m`: the length of pair 1-2's translation (or of each pair's, given a list);
* `known_distance`: the distance between the 3D points under two pixels of one view.  Each point is the
  pixel's ray cut with the plane of a planar primitive drawn there (the median of the cuts with the
  primitives covering the `WINDOW_PX` x `WINDOW_PX` network pixels around it), its depth then replaced by
  that of the surface through the matched points within `MATCH_RADIUS_PX` of the pixel (`match_correction`:
  an inverse-depth plane fitted to the pair's triangulated inliers, so the point has the photos' depth
  ratios and the pose's scale, which the network's depth often lacks).  Where fewer than
  `MIN_MATCH_NEIGHBOURS` matched points are that near, they do not lie on one surface, or the network draws
  the pixel off their surface, the point keeps the network's depth and `warning` names it (its surface is
  uncertain; the scale may be off).  A pixel on which no primitive is drawn gives no point: the scale stays
  the network's, with `warning` saying why;
* `poses`: camera-to-world matrices (OpenCV or ARKit/OpenGL camera axes) give T_1_from_k directly; each pair's
  primitives are scaled by the device's pair baseline over the pipeline's (matches + network depth).  Where
  the photos gave a pose (`twoview`), it is compared with the device's: a rotation difference above
  `POSE_ROTATION_FLAG_DEG` or a translation-direction difference above `POSE_DIRECTION_FLAG_DEG` flags the
  pair (`pose_checks`, `warning`); the device pose is used either way.

A later cue (e.g. the floor height) is one more input to `scene_scale`; a user hint always wins over it.

One rescale: `rescale_run` is the only code that multiplies a scene (the floor fusion,
`pipeline._floor_scale`, and the hint, `pipeline._scale`, both call it).  Every metric field of
result.json either is drawn after `_scale` from what it scales (poses, primitives, pair points, the floor
cue), or is scaled there.  The rule for a new metric field (e.g. `gravity.floor_height_m`,
`T_world_from_1`, a wall's width): compute it after `_scale` from the run's state (a step after `_refine`
does that by construction), or add it to `rescale_run`; and mark its schema field with `METRES`,
`SQUARE_METRES`, `POSE` or `NETWORK_METRES` (export/result_schema.py).
tests/twoview/test_scale_lengths.py walks the schema: an unmarked length-named field, or a marked one that
does not follow the hint (x2 hint: x2 length), fails.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
import torch

from plana3r_core.options import ScaleHint

WINDOW_PX = 5  # known distance: primitives within this square (network pixels) around each pixel
MIN_ALPHA = 0.5  # a pixel with less rendered coverage shows no plane
MATCH_NEIGHBOURS = 12  # known distance: matched points nearest to each pixel that correct its depth
MATCH_RADIUS_PX = 16.0  # ... within this distance (network pixels) of it: farther ones lie on other surfaces
MIN_MATCH_NEIGHBOURS = 5  # fewer such points: no correction, the point's surface is uncertain (warning)
MAX_MATCH_SPREAD = 0.05  # robust spread of their log depth about one surface above this: uncertain too
MAX_SURFACE_STEP = (
    0.1  # |log| of the network's depth at the pixel over its depth of that surface: another one
)
POSE_ROTATION_FLAG_DEG = 5.0  # device vs matched relative rotation: above this the photos contradict it
POSE_DIRECTION_FLAG_DEG = 30.0  # device vs matched translation direction (matched pairs only)
MIN_DIRECTION_BASELINE_M = 0.02  # device pair baselines below this: the direction is not compared
MIN_PAIR_BASELINE_M = 1e-3  # a pair shorter than this (device or pipeline) gives no scale factor
CV_FROM_GL = np.diag([1.0, -1.0, -1.0, 1.0])  # OpenGL/ARKit camera axes -> OpenCV camera axes

NETWORK, BASELINE, KNOWN_DISTANCE, POSES = "network", "baseline", "known_distance", "poses"
BASELINE_12 = "baseline between views 1 and 2"


@dataclass
class SceneScale:
    """The scale decided for a run (result.json `scale_source`, `scale`, `scale_warning`)."""

    factor: float = 1.0  # applied to the network-scale reconstruction (pair 1-2's factor for several)
    source: str = NETWORK  # NETWORK, BASELINE, KNOWN_DISTANCE, POSES
    network_scale: float | None = None  # the network's value of the hinted quantity (m)
    hint: float | None = None  # the user's value (m)
    quantity: str | None = None  # what network_scale / hint measure
    warning: str | None = None
    pair_factors: list[float] = field(default_factory=list)  # one per adjacent pair (empty: `factor` all)
    depth_factors: list[float] | None = None  # per pair, for the primitives where not the translation's
    pair_poses: list[np.ndarray] | None = None  # device T_a_from_b per pair (poses hint)
    pose_checks: list[dict] = field(default_factory=list)
    points_m: list[list[float]] | None = None  # known distance: the two 3D points (camera of the view)

    @property
    def given_poses(self) -> bool:
        return self.pair_poses is not None

    def factors(self, n_pairs: int) -> list[float]:
        """Translation factor per adjacent pair."""
        return list(self.pair_factors) if self.pair_factors else [self.factor] * n_pairs

    def depths(self, n_pairs: int) -> list[float]:
        """Primitive (depth) factor per adjacent pair: the translation's, except where the pair's translation
        length is not tied to the depth (no matched pose with a metric scale: see `depth_tied`)."""
        return list(self.depth_factors) if self.depth_factors is not None else self.factors(n_pairs)

    def summary(self) -> dict:
        """result.json `scale` (schema: result_schema.ScaleSummary)."""
        ratio = None
        if self.hint is not None and self.network_scale:
            ratio = self.hint / self.network_scale
        out = {
            "factor": self.factor,
            "quantity": self.quantity,
            "network_m": self.network_scale,
            "hint_m": self.hint,
            "ratio": ratio,
        }
        if self.pair_factors:
            out["pair_factors"] = list(self.pair_factors)
        if self.depth_factors is not None:
            out["depth_factors"] = list(self.depth_factors)
        if self.pose_checks:
            out["pose_checks"] = self.pose_checks
        if self.points_m is not None:
            out["points_m"] = self.points_m
        return out


def device_poses_opencv(hint: ScaleHint) -> list[np.ndarray]:
    """The hint's camera-to-world matrices with OpenCV camera axes."""
    Ts = [np.asarray(T, np.float64) for T in hint.poses]
    return [T @ CV_FROM_GL for T in Ts] if hint.convention == "arkit" else Ts


def rotation_angle_deg(R: np.ndarray) -> float:
    return math.degrees(math.acos(float(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0))))


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    c = float(a @ b / max(np.linalg.norm(a) * np.linalg.norm(b), 1e-12))
    return math.degrees(math.acos(float(np.clip(c, -1.0, 1.0))))


def _pose_check(pair: tuple[int, int], T_dev: np.ndarray, geo) -> dict:
    """Device relative pose vs what the photos said (geo: twoview.PairGeometry)."""
    from plana3r_core.twoview import SOURCE_MATCHES, SOURCE_NETWORK

    check = {"pair": list(pair), "pose_source": geo.pose_source, "rotation_diff_deg": None,
             "direction_diff_deg": None, "contradicted": False}  # fmt: skip
    if geo.pose_source == SOURCE_NETWORK:  # no pose from the photos: nothing to compare
        return check
    rot = rotation_angle_deg(geo.T_1_from_2[:3, :3].T @ T_dev[:3, :3])
    check["rotation_diff_deg"] = rot
    flag = rot > POSE_ROTATION_FLAG_DEG
    if geo.pose_source == SOURCE_MATCHES and np.linalg.norm(T_dev[:3, 3]) >= MIN_DIRECTION_BASELINE_M:
        d = _angle_deg(geo.T_1_from_2[:3, 3], T_dev[:3, 3])
        check["direction_diff_deg"] = d
        flag = flag or d > POSE_DIRECTION_FLAG_DEG
    check["contradicted"] = bool(flag)
    return check


def scene_scale(
    hint: ScaleHint | None, pair_poses: list[np.ndarray], twoview: list, locate=None
) -> SceneScale:
    """The scale of a run from the user's hint (None: the network's).

    pair_poses: the pipeline's T_a_from_b per adjacent pair (network scale); twoview: the pairs'
    PairGeometry; locate(view, pixels [2, 2]) -> ([2, 3] points (camera of the view, network scale), per
    point None or why its surface is uncertain) or a reason string, for a known distance."""
    lengths = [float(np.linalg.norm(T[:3, 3])) for T in pair_poses]
    if hint is None:
        return SceneScale(network_scale=lengths[0], quantity=BASELINE_12) if lengths else SceneScale()
    if hint.kind == BASELINE:
        wanted = hint.baseline_m if isinstance(hint.baseline_m, list) else [hint.baseline_m]
        if not lengths or lengths[0] < 1e-9:
            return SceneScale(
                source=NETWORK, warning="views 1 and 2 have no baseline: the network's scale kept"
            )
        factors = [w / max(n, 1e-9) for w, n in zip(wanted, lengths, strict=False)]
        factors = factors if len(wanted) > 1 else factors * len(lengths)
        depths, warning = _depth_factors(factors, twoview)
        return SceneScale(factors[0], BASELINE, lengths[0], wanted[0], BASELINE_12, warning,
                          pair_factors=factors if len(wanted) > 1 else [], depth_factors=depths)  # fmt: skip
    if hint.kind == KNOWN_DISTANCE:
        kd = hint.known_distance
        quantity = f"distance between two points of view {kd.view}"
        got = locate(kd.view, np.array([kd.p, kd.q], np.float64))
        if isinstance(got, str):
            return SceneScale(source=NETWORK, quantity=quantity, hint=kd.distance_m,
                              warning=f"known distance not used, network scale kept: {got}")  # fmt: skip
        got, notes = got
        uncertain = [f"point {name} {list(xy)}: {note}" for name, xy, note in zip("pq", (kd.p, kd.q), notes,
                     strict=True) if note]  # fmt: skip
        warning = None
        if uncertain:
            warning = ("known distance used, but the surface under " + "; ".join(uncertain) + ", so the "
                       "scale may be off (the network's depth is often wrong there: pick points on textured "
                       "surfaces both photos see)")  # fmt: skip
        d = float(np.linalg.norm(got[0] - got[1]))
        if not math.isfinite(d) or d < 1e-6:
            return SceneScale(source=NETWORK, quantity=quantity, hint=kd.distance_m,
                              warning="known distance not used, the network's scale kept: the two pixels "
                              "land on the same 3D point")  # fmt: skip
        f = kd.distance_m / d
        return SceneScale(f, KNOWN_DISTANCE, d, kd.distance_m, quantity, warning,
                          points_m=[[float(x) * f for x in X] for X in got])  # fmt: skip
    # poses
    C = device_poses_opencv(hint)
    dev = [np.linalg.inv(C[a]) @ C[a + 1] for a in range(len(C) - 1)]
    dev_len = [float(np.linalg.norm(T[:3, 3])) for T in dev]
    raw = [d / n if d >= MIN_PAIR_BASELINE_M and n >= MIN_PAIR_BASELINE_M and depth_tied(g) else None
           for d, n, g in zip(dev_len, lengths, twoview, strict=True)]  # fmt: skip
    valid = [f for f in raw if f is not None]
    fallback = float(np.median(valid)) if valid else 1.0
    factors = [fallback if f is None else f for f in raw]
    checks = [_pose_check((a, a + 1), dev[a], geo) for a, geo in enumerate(twoview)]
    flagged = [c["pair"] for c in checks if c["contradicted"]]
    warning = None
    if flagged:
        which = ", ".join(f"views {a + 1}-{b + 1}" for a, b in flagged)
        warning = (
            f"the photos contradict the device pose of {which} (rotation > {POSE_ROTATION_FLAG_DEG:g} deg or "
            f"direction > {POSE_DIRECTION_FLAG_DEG:g} deg off the matched pose); the device pose is used"
        )
    if not valid:
        warning = (
            warning + "; " if warning else ""
        ) + "no pair has a baseline: the network's depth scale kept"
    return SceneScale(
        factors[0],
        POSES,
        lengths[0],
        dev_len[0],
        BASELINE_12,
        warning,
        pair_factors=factors if len(factors) > 1 else [],
        pair_poses=dev,
        pose_checks=checks,
    )  # fmt: skip  (factors: the primitives'; translations: the device's)


def depth_tied(geo) -> bool:
    """Whether a pair's translation length is the network's depth scale (a matched pose with a metric
    scale from the triangulated inliers); a rotation-only pair's or the network's translation is not."""
    from plana3r_core.twoview import SOURCE_MATCHES

    return geo.pose_source == SOURCE_MATCHES and geo.scale is not None


def _depth_factors(factors: list[float], twoview: list) -> tuple[list[float] | None, str | None]:
    """Baseline hint: the primitives' factor per pair (None: the translation's everywhere) and a warning for
    pairs whose photos show too little parallax to tie a baseline to the depth (their depth keeps the
    median factor of the tied pairs, or the network's scale)."""
    tied = [depth_tied(g) for g in twoview]
    if all(tied):
        return None, None
    good = [f for f, t in zip(factors, tied, strict=True) if t]
    fallback = float(np.median(good)) if good else 1.0
    loose = ", ".join(f"views {a + 1}-{a + 2}" for a, t in enumerate(tied) if not t)
    kept = "the other pairs' factor" if good else "the network's depth scale"
    warning = (
        f"{loose}: no matched pose with a metric scale (too little parallax, or matching failed), so the "
        f"baseline sets the translation but not the depth there; the depth keeps {kept}"
    )
    return [f if t else fallback for f, t in zip(factors, tied, strict=True)], warning


def point_on_plane(
    pixels_net: np.ndarray, K_net: np.ndarray, prims, prim_id: np.ndarray, alpha: np.ndarray
) -> np.ndarray | str:
    """3D points (camera frame, where `prims` are) under network pixels [M, 2]: the pixel's ray cut with
    the planes of the primitives drawn in the WINDOW_PX square around it (median of the cuts)."""
    h, w = prim_id.shape
    centers = prims.centers.double().cpu().numpy()
    normals = prims.normals.double().cpu().numpy()
    out = []
    r = WINDOW_PX // 2
    for x, y in pixels_net:
        u, v = int(round(x)), int(round(y))
        if not (0 <= u < w and 0 <= v < h) or alpha[v, u] < MIN_ALPHA or prim_id[v, u] < 0:
            return f"pixel [{x:.0f}, {y:.0f}] (network pixels) falls on no plane"
        win = prim_id[max(v - r, 0) : v + r + 1, max(u - r, 0) : u + r + 1]
        ok = alpha[max(v - r, 0) : v + r + 1, max(u - r, 0) : u + r + 1] >= MIN_ALPHA
        ids = win[ok & (win >= 0)]
        d = np.linalg.solve(K_net, np.array([x, y, 1.0]))
        n, c = normals[ids], centers[ids]
        den = n @ d
        lam = np.einsum("ij,ij->i", n, c)[np.abs(den) > 1e-9] / den[np.abs(den) > 1e-9]
        lam = lam[lam > 0]
        if not lam.size:
            return f"pixel [{x:.0f}, {y:.0f}] (network pixels) falls on no plane in front of the camera"
        out.append(float(np.median(lam)) * d)
    return np.stack(out)


def match_correction(
    px: np.ndarray, z_at: np.ndarray, tri_px: np.ndarray, tri_z: np.ndarray, depth: np.ndarray
) -> tuple[np.ndarray, list[str | None]]:
    """Per query pixel [M, 2] (network pixels): (the depth factor, why the point's surface is uncertain or
    None).  The factor is the median of triangulated depth / rendered depth over the matched points within
    MATCH_RADIUS_PX of the pixel (at most the MATCH_NEIGHBOURS nearest): the matches' structure has the
    photos' depth ratios and the pose's scale, which the network's depth often lacks.  With fewer than
    MIN_MATCH_NEIGHBOURS such points, or points whose ratios disagree (robust spread of the log ratios above
    MAX_MATCH_SPREAD), the factor is 1 (the network's depth) and the surface is uncertain: farther matches
    lie on other surfaces (a wall behind a table top), whose ratio would move the point off its own."""
    h, w = depth.shape
    u = np.clip(np.rint(tri_px[:, 0]).astype(int), 0, w - 1)
    v = np.clip(np.rint(tri_px[:, 1]).astype(int), 0, h - 1)
    z_net = depth[v, u]
    ok = (z_net > 0) & (tri_z > 0)
    out, notes = np.ones(len(px)), []
    where, z_tri = tri_px[ok], tri_z[ok]
    for i, x in enumerate(px):
        dist = np.linalg.norm(where - x, axis=1)
        near = np.argsort(dist)[:MATCH_NEIGHBOURS]
        near = near[dist[near] <= MATCH_RADIUS_PX]
        if len(near) < MIN_MATCH_NEIGHBOURS:
            notes.append(f"{len(near)} matched points within {MATCH_RADIUS_PX:g} network pixels "
                         f"(< {MIN_MATCH_NEIGHBOURS}): its depth is the network's alone")  # fmt: skip
            continue
        z_fit, spread = _local_surface(where[near], z_tri[near], x)
        if spread > MAX_MATCH_SPREAD or not z_fit > 0:
            notes.append(f"the {len(near)} matched points around it do not lie on one surface (spread "
                         f"{spread:.2f} > {MAX_MATCH_SPREAD:g}): its depth is the network's")  # fmt: skip
            continue
        z_net_fit, _ = _local_surface(where[near], z_net[ok][near], x)
        step = abs(math.log(z_at[i] / z_net_fit)) if z_net_fit > 0 else math.inf
        if step > MAX_SURFACE_STEP:
            notes.append(f"the network draws it {math.exp(step):.2f}x off the surface of the {len(near)} "
                         f"matched points around it (another object in front or behind?): its depth is the "
                         f"network's alone")  # fmt: skip
            continue
        out[i] = z_fit / z_at[i]
        notes.append(None)
    return out, notes


def _local_surface(px: np.ndarray, z: np.ndarray, x: np.ndarray) -> tuple[float, float]:
    """The depth at pixel x of the surface through matched points (pixels px [M, 2], depth z [M]): on a
    plane the inverse depth is affine in the pixel, so 1/z = a u + b v + c is fitted (a constant 1/z where
    the points do not span two directions), and the robust spread of the points' log depth residuals."""
    A = np.c_[px - x, np.ones(len(px))]
    if np.linalg.svd(A[:, :2] - A[:, :2].mean(0), compute_uv=False)[-1] < 0.25 * math.sqrt(len(px)):
        A = A[:, 2:]
    coef = np.linalg.lstsq(A, 1.0 / z, rcond=None)[0]
    fit = A @ coef
    res = np.log(np.clip(fit, 1e-9, None) * z)
    return 1.0 / coef[-1] if coef[-1] > 0 else -1.0, 1.4826 * float(np.median(np.abs(res)))


def rescale(T_pairs: list[np.ndarray], T_1_from: list[torch.Tensor], view_prims: list, sc: SceneScale):
    """Apply `sc` to the chained poses and the primitives (frame 0).  Returns (new pair poses, new chain,
    new view primitives); view k's primitives are scaled in camera k by the factor of the pair that brought
    it in (view 0: pair 0's)."""
    from plana3r_core.geometry import chain_poses, invert_pose

    n_pairs = len(T_pairs)
    factors = sc.factors(n_pairs) or [sc.factor]  # one view: no pair, the primitives alone
    depths = sc.depths(n_pairs) or [sc.factor]
    new_pairs = []
    for i, T in enumerate(T_pairs):
        if sc.pair_poses is not None:
            new_pairs.append(np.array(sc.pair_poses[i], np.float64))
        else:
            Tn = np.array(T, np.float64)
            Tn[:3, 3] *= factors[i]
            new_pairs.append(Tn)
    ref = T_1_from[0]
    chain = chain_poses([torch.from_numpy(T).to(ref) for T in new_pairs]) if new_pairs else list(T_1_from)
    prims_out = []
    for k, prims in enumerate(view_prims):
        if prims is None:  # a view without primitives (none drawn yet)
            prims_out.append(None)
            continue
        f = depths[max(k - 1, 0)]
        local = prims.transformed(invert_pose(T_1_from[k]).to(prims.centers), new_frame=k)
        local = replace(local, centers=local.centers * f, radii=local.radii * f)
        prims_out.append(local.transformed(chain[k].to(prims.centers), new_frame=0))
    return new_pairs, chain, prims_out


def rescale_pair_targets(
    geo,
    T_pair: np.ndarray,
    factor: float,
    K_a: np.ndarray | None = None,
    K_b: np.ndarray | None = None,
    given_pose: bool = False,
    contradicted: bool = False,
) -> None:
    """Bring a pair's PairGeometry (the refinement's metric targets) onto the new scale / pose in place:
    the triangulated inliers scaled by `factor`, or, for a device pose (K_a, K_b needed), triangulated again
    through it (none where the photos contradict it).  Its reported fields (scale_m, inliers, ...) stay the
    photos'."""
    from plana3r_core.twoview.pose import bearings
    from plana3r_core.twoview.scale import MIN_POINT_ANGLE_DEG, triangulate

    geo.T_1_from_2 = np.array(T_pair, np.float64)
    if geo.points_1 is None:
        return
    if not given_pose:
        geo.points_1 = geo.points_1 * factor
        return
    if contradicted:
        geo.points_1 = geo.pixels_1 = geo.pixels_2 = None
        return
    T_b_from_a = np.linalg.inv(geo.T_1_from_2)
    X1, z1, z2, ang = triangulate(T_b_from_a[:3, :3], T_b_from_a[:3, 3], bearings(geo.pixels_1, K_a),
                                  bearings(geo.pixels_2, K_b))  # fmt: skip
    keep = (z1 > 0) & (z2 > 0) & (ang >= MIN_POINT_ANGLE_DEG)
    if not keep.any():
        geo.points_1 = geo.pixels_1 = geo.pixels_2 = None
        return
    geo.points_1, geo.pixels_1, geo.pixels_2 = X1[keep], geo.pixels_1[keep], geo.pixels_2[keep]


def rescale_run(run, sc: SceneScale) -> None:
    """THE one rescale of a run (pipeline._Run, in place): every metric quantity it holds before the planes
    stage follows `sc`.  The chained poses and the primitives (`rescale`), each pair's pose and
    triangulated points (`rescale_pair_targets`), and the floor cue (pair 1-2's depth factor).  Used by the
    floor fusion (`pipeline._floor_scale`) and the hint (`pipeline._scale`); the planes (offset, centroid,
    boundary, area), the depth maps, `points_m` and everything later (gravity, layout) are drawn from these
    afterwards.  A new metric quantity computed before `_scale` must be scaled here (or be computed after
    it), and its result.json field marked in export/result_schema.py (module docstring, "Lengths")."""
    pair_T = [g.T_1_from_2 for g in run.twoview]
    new_pairs, run.T_1_from, run.view_prims = rescale(pair_T, run.T_1_from, run.view_prims, sc)
    checks = {tuple(c["pair"]): c["contradicted"] for c in sc.pose_checks}
    factors, depths = sc.factors(len(pair_T)), sc.depths(len(pair_T))
    for a, geo in enumerate(run.twoview):  # pair (a, a + 1): its refinement targets follow
        rescale_pair_targets(geo, new_pairs[a], factors[a], run.k_uploaded(a), run.k_uploaded(a + 1),
                             sc.given_poses, checks.get((a, a + 1), False))  # fmt: skip
    if run.floor is not None:  # found in pair 1-2's points, camera 1: the depth factor of that pair
        run.floor = run.floor.scaled(depths[0] if depths else sc.factor)
