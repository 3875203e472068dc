"""Images in, `Reconstruction` out, as a list of named steps (`reconstruct`):

    validate -> focal -> preprocess -> encode -> decode -> heads -> twoview -> bundle -> floor_scale
    -> scale -> shape -> refine -> gravity -> snap -> render -> planes

N views are processed as the pairs (0, 1), (1, 2), ..., (N-2, N-1) ("pairwise chaining", as published): each
pair gives T_i_from_{i+1}, chained into T_1_from_k.  The steps, in the order `reconstruct` runs them:

* `validate` checks the images and intrinsics.
* `focal` (first, as it changes K) estimates a shared focal length from the matches for the views whose K is
  only the prior (`intrinsics_source` "prior", `options.focal_from_matches`; plana3r_core.twoview.focal);
  `twoview` reuses its matches.
* `preprocess`, `encode`, `decode`: every image is encoded once; the pairs are decoded in one batch (per
  network size).  `heads` runs the network's heads per pair (its pose, both views' primitives).
* `twoview` (plana3r_core.twoview, docs/twoview.md) replaces each pair's pose by the one from image matches
  with the network's metric scale (or keeps the network's, by `options.pose` and the degeneracy rules) and
  moves the pair's second view's primitives onto that pose (re-registration) before chaining.
* `bundle` (N > 2, `options.bundle`; plana3r_core.twoview.bundle) ties the chained views together: one bundle
  adjustment over the pairs' tracks and one metric scale for the scene, every view's primitives moved onto
  its adjusted pose (the chain is kept when that is not possible, and the result says why).
* `floor_scale` finds the floor in pair (0, 1)'s triangulated matches (the planes stage merges the primitives
  on it) and, with `options.floor_prior`, fuses the metric scale with the camera's height above it
  (twoview.floor).
* `scale` applies the user's scale hint (`options.scale`, plana3r_core.scaling): one factor for the poses and
  the primitives together, or the device's poses (a hint wins over the floor fusion).
* `shape` (`options.depth_shape`, plana3r_core.twoview.shape) corrects each view's depth shape by its pair's
  triangulated inliers at the final scale: a log-depth remap and per-primitive factors, each primitive moved
  along its viewing ray.
* `refine` optimises the primitives against both photos of every pair whose pose came from the matches, or
  the device's (`options.refine`).
* `gravity` (`options.gravity`; plana3r_core.room.gravity) finds the vertical and the room's horizontal axes
  in view 1's frame from every view's LSD line segments, fused through the rotations of T_1_from_k (the floor
  in the matches and the network's primitives as checks and fall-backs).
* `snap` (`options.snap`, plana3r_core.room.snap) turns the primitives whose normals lie near a room axis of
  the scene's gravity onto it, before `render` draws every view's depth from them.
* `render` draws every view's own primitives into its own camera at the uploaded resolution; then `planes`
  (plana3r_core.planes.stage): merge + segmentation.

Primitives: pair (0, 1) contributes both views' primitives, every later pair only its second view's.  A
single image is run as the pair (image, image) and keeps view 1's primitives (no two-view stage).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import Tensor, nn

from plana3r_core.geometry import chain_poses, invert_pose
from plana3r_core.inputs.photo import SOURCES, prior_intrinsics
from plana3r_core.inputs.preprocess import Geometry, check_image, check_intrinsics, prepare_image
from plana3r_core.inputs.resolution import MAX_OUTPUT_SIDE, bound_view
from plana3r_core.options import ReconstructOptions
from plana3r_core.planes.stage import build_planes
from plana3r_core.primitives import Primitives
from plana3r_core.reconstruction import Reconstruction, ViewResult
from plana3r_core.scaling import SceneScale

logger = logging.getLogger(__name__)

Progress = Callable[[str, float], None]
MAX_VIEWS = 64


class _Stages:
    """Per-stage wall-clock timings and progress reports."""

    def __init__(self, progress: Progress | None, device: torch.device) -> None:
        self.progress = progress
        self.device = device
        self.timings_ms: dict[str, float] = {}

    def report(self, stage: str, fraction: float) -> None:
        if self.progress is not None:
            self.progress(stage, float(min(max(fraction, 0.0), 1.0)))

    def add(self, name: str, ms: float) -> None:
        self.timings_ms[name] = self.timings_ms.get(name, 0.0) + ms

    @contextmanager
    def timed(self, name: str):
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)
        t0 = time.perf_counter()
        yield
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)
        self.add(name, (time.perf_counter() - t0) * 1e3)


@dataclass
class _PairHeads:
    """The network's answer for one adjacent pair (a, b), in view a's camera frame."""

    T_net: Tensor  # [4, 4] float64 T_a_from_b predicted by the network
    prims: tuple[Primitives, Primitives]  # view a's and view b's primitives (b placed with T_net)


@dataclass
class _Run:
    """State handed from one step to the next."""

    images: Sequence[np.ndarray]
    Ks: list[np.ndarray | None]  # uploaded K per view (None: predicted FoV)
    sources: list[str]  # where each view's K came from (inputs.photo.SOURCES)
    model: nn.Module
    options: ReconstructOptions
    stages: _Stages
    render_backend: str | None
    device: torch.device
    dtype: torch.dtype
    tensors: list[Tensor] = field(default_factory=list)
    geos: list[Geometry] = field(default_factory=list)
    K_net: list[Tensor | None] = field(default_factory=list)  # network-pixel K per view
    feats: list = field(default_factory=list)
    decoded: dict = field(default_factory=dict)
    heads: list[_PairHeads] = field(default_factory=list)
    twoview: list = field(default_factory=list)  # twoview.PairGeometry per pair (N > 1)
    T_1_from: list[Tensor] = field(default_factory=list)
    view_prims: list[Primitives | None] = field(default_factory=list)
    bundle: object | None = None  # twoview.bundle.BundleSolution (N > 2)
    floor: object | None = None  # twoview.floor.FloorCue of pair (0, 1) (current scale), None: no floor
    floor_scale: dict | None = None  # the floor fusion's numbers (result.json "scale"); None: not run
    matches: dict = field(default_factory=dict)  # (a, b) -> twoview.Matches computed by the focal step
    focal: dict = field(default_factory=dict)  # view -> FocalEstimate.summary() (views whose K was a prior)
    scale: SceneScale = field(default_factory=SceneScale)  # the scene's metric scale (_scale)
    shape: dict = field(default_factory=dict)  # view -> twoview.shape summary (_shape, result.json)
    uploaded_hw: list[tuple[int, int]] = field(default_factory=list)  # (H, W) as uploaded, before bounding
    gravity: object | None = None  # room.frame.Gravity of the scene (_gravity; None: step off)

    @property
    def n(self) -> int:
        return len(self.images)

    @property
    def pairs(self) -> list[tuple[int, int]]:
        return [(i, i + 1) for i in range(self.n - 1)] if self.n > 1 else [(0, 0)]

    def k_uploaded(self, k: int) -> np.ndarray:
        K = self.Ks[k]
        return (
            K if K is not None else self.geos[k].intrinsics_to_uploaded(self.K_net[k].double().cpu().numpy())
        )


def _validate(
    images: Sequence[np.ndarray], intrinsics, model: nn.Module, sources: Sequence[str] | None
) -> tuple[list[np.ndarray | None], list[str]]:
    """(K per view in uploaded pixels, where each came from): given, the prior (`inputs.photo`) for a model
    that needs K and got none, None for a FoV model's predicted one ("network")."""
    if isinstance(images, np.ndarray) and images.ndim == 3:
        raise TypeError("images must be a list of [H, W, 3] arrays (wrap a single image in a list)")
    if len(images) < 1:
        raise ValueError("at least one image is needed")
    if len(images) > MAX_VIEWS:
        raise ValueError(f"at most {MAX_VIEWS} images per reconstruction, got {len(images)}")
    for i, im in enumerate(images):
        check_image(im, i)
    if not hasattr(model, "config"):
        raise TypeError("model must be a Plana3R module (from plana3r_core.model.load_model)")
    fov = model.config.predicts_fov
    if intrinsics is None:
        intrinsics = [None] * len(images)
    elif isinstance(intrinsics, np.ndarray) and intrinsics.shape == (3, 3):
        intrinsics = [intrinsics] * len(images)  # one K for all views
    if len(intrinsics) != len(images):
        raise ValueError(f"got {len(intrinsics)} intrinsics for {len(images)} images (one 3x3 K per image)")
    Ks: list[np.ndarray | None] = []
    default: list[str] = []
    for i, (K, im) in enumerate(zip(intrinsics, images, strict=True)):
        H, W = im.shape[:2]
        if K is None:
            Ks.append(None if fov else prior_intrinsics(W, H).matrix())
            default.append("network" if fov else "prior")
        else:
            Ks.append(check_intrinsics(K, H, W, i))
            default.append("given")
    if sources is None:
        return Ks, default
    sources = list(sources)
    if len(sources) != len(images):
        raise ValueError(f"got {len(sources)} intrinsics_source values for {len(images)} images (one each)")
    for i, src in enumerate(sources):
        if src not in SOURCES:
            raise ValueError(f"intrinsics_source[{i}] must be one of {list(SOURCES)}, got {src!r}")
    if any((s == "network") != (K is None) for s, K in zip(sources, Ks, strict=True)):
        raise ValueError("intrinsics_source: 'network' exactly for the views without K (FoV models)")
    return Ks, sources


def _group_by_shape(items: Sequence[tuple[int, ...]]) -> dict[tuple[int, ...], list[int]]:
    groups: dict[tuple[int, ...], list[int]] = {}
    for i, key in enumerate(items):
        groups.setdefault(key, []).append(i)
    return groups


def _focal(run: _Run) -> None:
    """A shared focal length from the matches for the views whose K is only the prior (docs/twoview.md):
    per image size, the adjacent pairs of such views; a reliable estimate replaces fx = fy of those views
    (intrinsics_source "matches"), otherwise they keep the prior and the reason is recorded."""
    if not run.options.focal_from_matches or run.n == 1 or "prior" not in run.sources:
        return
    from plana3r_core.twoview.focal import SOURCE, FocalEstimate, estimate_focal
    from plana3r_core.twoview.match import match_images

    groups = _group_by_shape([run.images[k].shape[:2] if s == "prior" else (-1,) for k, s in
                              enumerate(run.sources)])  # fmt: skip
    for key, views in groups.items():
        if key == (-1,):
            continue
        pairs = [(a, b) for a, b in run.pairs if a in views and b in views]
        paired = {k for p in pairs for k in p}
        for k in set(views) - paired:
            none = FocalEstimate(False, "no adjacent view with a prior focal length and the same image size")
            run.focal[k] = none.summary(float(run.Ks[k][0, 0]))
        if not pairs:
            continue
        with run.stages.timed("match"):
            for a, b in pairs:
                run.matches[(a, b)] = match_images(run.images[a], run.images[b])
        K0 = run.Ks[min(paired)]
        h, w = key
        with run.stages.timed("focal"):
            est = estimate_focal([run.matches[p] for p in pairs], (w, h), (float(K0[0, 2]), float(K0[1, 2])),
                                 prior_focal=float(K0[0, 0]))  # fmt: skip
        for k in paired:
            run.focal[k] = est.summary(float(run.Ks[k][0, 0]))
            if est.reliable:
                K = run.Ks[k].copy()
                K[0, 0] = K[1, 1] = est.focal_px
                run.Ks[k], run.sources[k] = K, SOURCE


def _preprocess(run: _Run) -> None:
    run.stages.report("preprocess", 0.0)
    with run.stages.timed("preprocess"):
        for i, im in enumerate(run.images):
            t, g = prepare_image(im, run.model.config.long_side, run.model.config.patch_size)
            run.tensors.append(t)
            run.geos.append(g)
            run.stages.report("preprocess", (i + 1) / run.n)
        run.K_net = [
            None if K is None else torch.from_numpy(g.intrinsics_to_network(K)).to(run.device, run.dtype)
            for K, g in zip(run.Ks, run.geos, strict=True)
        ]


def _encode(run: _Run) -> None:
    """Encode every image once (batched per network size)."""
    run.stages.report("encode", 0.0)
    run.feats = [None] * run.n
    with run.stages.timed("encode"):
        groups = _group_by_shape([tuple(t.shape) for t in run.tensors])
        done = 0
        for idx in groups.values():
            f, pos, grid = run.model.encode(
                torch.stack([run.tensors[i] for i in idx]).to(run.device, run.dtype)
            )
            for j, i in enumerate(idx):
                run.feats[i] = (f[j : j + 1], pos[j : j + 1], grid)
            done += len(idx)
            run.stages.report("encode", done / run.n)


def _decode(run: _Run) -> None:
    """Decode the adjacent pairs (batched per pair of network sizes)."""
    pairs, feats = run.pairs, run.feats
    run.stages.report("decode", 0.0)
    with run.stages.timed("decode"):
        groups = _group_by_shape([(feats[a][2], feats[b][2]) for a, b in pairs])
        done = 0
        for idx in groups.values():
            sel = [pairs[k] for k in idx]
            d1, d2 = run.model.decode(
                torch.cat([feats[a][0] for a, _ in sel]),
                torch.cat([feats[a][1] for a, _ in sel]),
                torch.cat([feats[b][0] for _, b in sel]),
                torch.cat([feats[b][1] for _, b in sel]),
            )
            for j, p in enumerate(sel):
                run.decoded[p] = (d1[j : j + 1], d2[j : j + 1])
            done += len(idx)
            run.stages.report("decode", done / len(pairs))


def _heads(run: _Run) -> None:
    """The network's pose and both views' primitives for every pair (HPPA selection inside)."""
    run.stages.report("primitives", 0.0)
    K_net, feats = run.K_net, run.feats
    with run.stages.timed("heads"):
        for a, b in run.pairs:
            d1, d2 = run.decoded[(a, b)]
            out = run.model.predict(
                d1, d2, feats[a][2], feats[b][2],
                None if K_net[a] is None else K_net[a][None],
                None if K_net[b] is None else K_net[b][None],
                g_th=run.options.g_th,
            )  # fmt: skip
            prims = []
            for v, k in ((0, a), (1, b)):
                p = out["views"][v]["primitives"][0]
                p.view = torch.full_like(p.view, k)
                prims.append(p)
                if K_net[k] is None:
                    K_net[k] = out["views"][v]["K"][0]
            run.heads.append(_PairHeads(out["pose"]["T_1_from_2"][0].to(torch.float64), tuple(prims)))
    run.stages.report("primitives", 0.5)


def _network_depth(run: _Run, prims: Primitives, k: int, T_cam_from_pair: Tensor):
    """The network's depth of view k (its own primitives, network resolution) for the metric scale."""
    from plana3r_core.render import alpha_normalised_depth, render_primitives
    from plana3r_core.twoview.scale import DepthMap

    h, w = run.geos[k].network_size
    r = render_primitives(prims.centers, prims.quats, prims.radii, run.K_net[k].to(prims.centers),
                          T_cam_from_pair.to(prims.centers), h, w, backend=run.render_backend)  # fmt: skip
    return DepthMap(alpha_normalised_depth(r).double().cpu().numpy(), run.geos[k].affine)


def _twoview(run: _Run) -> None:
    """Per pair: pose from matches + metric scale (or the network's), re-registration of view b, chaining."""
    from plana3r_core.twoview import estimate_pair

    if run.n == 1:
        run.T_1_from = [torch.eye(4, dtype=torch.float64, device=run.device)]
        run.view_prims = [run.heads[0].prims[0]]
        return
    run.stages.report("twoview", 0.0)
    pair_poses: list[Tensor] = []
    run.view_prims = [None] * run.n
    for n, ((a, b), h) in enumerate(zip(run.pairs, run.heads, strict=True)):
        depths = (None, None)
        if run.options.pose != "network":
            with run.stages.timed("scale"):
                eye = torch.eye(4, dtype=torch.float64)
                depths = (_network_depth(run, h.prims[0], a, eye), _network_depth(run, h.prims[1], b,
                          invert_pose(h.T_net)))  # fmt: skip
        geo = estimate_pair(run.images[a], run.images[b], run.k_uploaded(a), run.k_uploaded(b),
                            h.T_net.cpu().numpy(), *depths, mode=run.options.pose,
                            matches=run.matches.get((a, b)))  # fmt: skip
        for name, ms in geo.timings_ms.items():
            run.stages.add(name, ms)
        run.twoview.append(geo)
        T_pair = torch.from_numpy(geo.T_1_from_2).to(h.T_net)
        prims_b = h.prims[1].transformed(T_pair @ invert_pose(h.T_net), new_frame=0)  # re-registration
        pair_poses.append(T_pair)
        run.T_1_from = chain_poses(pair_poses)
        if n == 0:
            run.view_prims[a] = h.prims[0]
        T_1_from_a = run.T_1_from[a].to(prims_b.centers)
        run.view_prims[b] = prims_b.transformed(T_1_from_a, new_frame=0) if a else prims_b
        run.stages.report("twoview", (n + 1) / len(run.pairs) * (0.5 if run.options.refine else 1.0))


def _bundle(run: _Run) -> None:
    """N > 2: one bundle adjustment over the pairs' tracks and one metric scale for the scene (options.bundle;
    docs/twoview.md "N views"); every view's primitives move with its new pose (re-registration), and each
    pair's triangulated points become the adjusted ones (the refinement's depth targets)."""
    from plana3r_core.twoview import bundle as nview

    if run.n <= 2:
        return
    if not run.options.bundle or run.options.pose == "network":
        why = "bundle=false requested" if not run.options.bundle else "pose=network requested"
        run.bundle = nview.BundleSolution(nview.STATUS_CHAINED, why)
        return
    with run.stages.timed("bundle"):
        depths = [
            _network_depth(run, run.view_prims[k], k, invert_pose(T)) for k, T in enumerate(run.T_1_from)
        ]
        Ks, sizes = (
            [run.k_uploaded(k) for k in range(run.n)],
            [(im.shape[1], im.shape[0]) for im in run.images],
        )
        T_1_from = [T.cpu().numpy() for T in run.T_1_from]

        def skip(a: int, c: int):  # the non-adjacent pair (a, c), where the adjacent ones tie too little
            return nview.skip_pair(run.images[a], run.images[c], Ks[a], Ks[c], T_1_from[a], T_1_from[c], a, c)

        run.bundle = nview.bundle_adjust(run.pairs, run.twoview, T_1_from, Ks, sizes, depths, skip)
    if run.bundle.status != nview.STATUS_ADJUSTED:
        logger.info("N-view bundle adjustment not used: %s", run.bundle.reason)
        return
    for k, T_old in enumerate(run.T_1_from):
        T_new = torch.from_numpy(run.bundle.T_1_from[k]).to(T_old)
        prims = run.view_prims[k]  # re-registration: each view's primitives move with its pose
        run.view_prims[k] = prims.transformed((T_new @ invert_pose(T_old)).to(prims.centers), new_frame=0)
        run.T_1_from[k] = T_new
    run.twoview = [
        nview.adjusted_pair(run.bundle, a, b, g) for (a, b), g in zip(run.pairs, run.twoview, strict=True)
    ]


def _floor_scale(run: _Run) -> None:
    """The floor in pair (0, 1)'s triangulated matches (always: the planes stage merges the primitives on
    it) and, with `options.floor_prior`, the fusion of the network's scale with the camera height above it:
    one factor on every length (poses, primitives, triangulated points).  A user's scale (options.scale,
    when present) wins: no fusion.  docs/twoview.md, "The floor"."""
    from plana3r_core.scaling import SceneScale, rescale_run  # the one rescale (the hint's too)
    from plana3r_core.twoview import SOURCE_MATCHES
    from plana3r_core.twoview.floor import floor_from_points, fuse_scale

    if run.n == 1 or run.twoview[0].pose_source != SOURCE_MATCHES:
        return
    run.floor = floor_from_points(run.twoview[0].points_1)
    if run.floor is not None:
        run.floor.pixels = run.twoview[0].pixels_1[run.floor.inliers]
    if not run.options.floor_prior or getattr(run.options, "scale", None) is not None:
        return
    fusion = fuse_scale(run.floor)
    baseline = float(np.linalg.norm(run.twoview[0].T_1_from_2[:3, 3]))
    run.floor_scale = {
        "network_baseline_m": baseline, "fused_baseline_m": baseline * fusion.factor,
        "floor_factor": fusion.floor_factor, "factor": fusion.factor, "floor_weight": fusion.weight,
        "reason": fusion.reason,
    }  # fmt: skip
    f = fusion.factor
    if f == 1.0:
        return
    rescale_run(run, SceneScale(factor=f))
    for geo in run.twoview:  # the fused scale is the pairs' metric scale now (a hint leaves it the photos')
        geo.scale = None if geo.scale is None else geo.scale * f


def _locate(run: _Run, k: int, pixels: np.ndarray):
    """3D points (camera k, current scale) under uploaded pixels of view k, on the planes drawn there, each
    corrected by the matched points around it (plana3r_core.scaling.point_on_plane, match_correction), and
    per point None or why its surface is uncertain; or why there is no point."""
    from plana3r_core.render import alpha_normalised_depth, render_primitives
    from plana3r_core.scaling import match_correction, point_on_plane

    prims = run.view_prims[k]
    prims_k = prims.transformed(invert_pose(run.T_1_from[k]).to(prims.centers), new_frame=k)
    h, w = run.geos[k].network_size
    r = render_primitives(prims_k.centers, prims_k.quats, prims_k.radii, run.K_net[k].to(prims.centers),
                          torch.eye(4).to(prims.centers), h, w, backend=run.render_backend)  # fmt: skip
    (H, W), (h_b, w_b) = run.uploaded_hw[k], run.images[k].shape[:2]  # uploaded -> bounded -> network
    pixels = (np.asarray(pixels, np.float64) + 0.5) * [w_b / W, h_b / H] - 0.5
    A = run.geos[k].affine
    px = (np.c_[pixels, np.ones(len(pixels))] @ A.T)[:, :2]
    X = point_on_plane(px, run.K_net[k].double().cpu().numpy(), prims_k, r.prim_id.cpu().numpy(),
                       r.alpha.float().cpu().numpy())  # fmt: skip
    if isinstance(X, str):
        return X
    if not run.twoview:
        return X, ["one view: no matched points to check its depth, which is the network's alone"] * len(X)
    first = k < len(run.twoview)  # view k is view a of pair k, else view b of pair k - 1
    geo = run.twoview[k if first else k - 1]
    if geo.points_1 is None:
        return X, ["no triangulated matches in this view: its depth is the network's alone"] * len(X)
    P = geo.points_1 if first else (geo.points_1 - geo.T_1_from_2[:3, 3]) @ geo.T_1_from_2[:3, :3]
    tri_px = (np.c_[geo.pixels_1 if first else geo.pixels_2, np.ones(len(P))] @ A.T)[:, :2]
    depth = alpha_normalised_depth(r).double().cpu().numpy()
    factors, notes = match_correction(px, X[:, 2], tri_px, P[:, 2], depth)
    return X * factors[:, None], notes


def _scale(run: _Run) -> None:
    """The user's scale hint (options.scale) on every length of the run at once (scaling.rescale_run)."""
    from plana3r_core import scaling

    if run.options.scale is None:
        run.scale = scaling.scene_scale(None, [g.T_1_from_2 for g in run.twoview], run.twoview)
        return
    with run.stages.timed("scale_hint"):
        pair_T = [g.T_1_from_2 for g in run.twoview]
        run.scale = sc = scaling.scene_scale(run.options.scale, pair_T, run.twoview,
                                             lambda k, px: _locate(run, k, px))  # fmt: skip
        if sc.source != scaling.NETWORK:
            scaling.rescale_run(run, sc)  # the one rescale: poses, primitives, pair points, floor


def _refinable(run: _Run, n: int) -> bool:
    """Whether pair n's photos may be compared through its pose: one from the matches, or the device's
    (unless the photos contradict it)."""
    from plana3r_core.twoview import SOURCE_MATCHES

    if run.scale.given_poses:
        return not run.scale.pose_checks[n]["contradicted"]
    return run.twoview[n].pose_source == SOURCE_MATCHES


def _pair_points(run: _Run, k: int, geo, first: bool) -> tuple[np.ndarray, np.ndarray]:
    """A pair's triangulated inliers as seen by its view k (view a: first): network pixels [M, 2] of view k
    and depth [M] in camera k, at the current scale."""
    X = (
        geo.points_1
        if first
        else geo.points_1 @ geo.T_1_from_2[:3, :3] - geo.T_1_from_2[:3, 3] @ geo.T_1_from_2[:3, :3]
    )
    px = np.c_[geo.pixels_1 if first else geo.pixels_2, np.ones(len(X))] @ run.geos[k].affine.T
    return px[:, :2], X[:, 2]


def _shape(run: _Run) -> None:
    """Depth shape from the matches (options.depth_shape; plana3r_core.twoview.shape, docs/twoview.md): each
    view's primitives corrected, about its camera centre, by the triangulated inliers of the pair that brought
    it in (view 1: pair 1-2), at the final scale.  "hint" (default): only when a user's scale hint set that
    scale (the measured gain; docs/quality.md "Run 10").  A pair whose photos may not be compared through its
    pose (`_refinable`) leaves its view as it is."""
    from plana3r_core.scaling import NETWORK

    mode = run.options.depth_shape
    if mode == "off" or run.n == 1:
        return
    from plana3r_core.twoview.shape import correct_view, not_applied

    if mode == "hint" and run.scale.source == NETWORK:
        why = "no scale hint used (the network's scale): the network's depth kept (depth_shape 'hint')"
        run.shape = {k: not_applied(why) for k in range(run.n)}
        return
    with run.stages.timed("depth_shape"):
        for k in range(run.n):
            n, first = (0, True) if k == 0 else (k - 1, False)
            geo = run.twoview[n]
            if not _refinable(run, n) or geo.points_1 is None:
                run.shape[k] = not_applied("no triangulated matches through a pose from the photos (or a "
                                           "contradicted device pose)")  # fmt: skip
                continue
            T = run.T_1_from[k]
            prims = run.view_prims[k]
            local = prims.transformed(invert_pose(T).to(prims.centers), new_frame=k)
            px, z = _pair_points(run, k, geo, first)
            local, run.shape[k] = correct_view(local, run.K_net[k], run.geos[k].network_size, px, z,
                                               backend=run.render_backend)  # fmt: skip
            run.view_prims[k] = local.transformed(T.to(prims.centers), new_frame=0)


def _refine_view(run: _Run, k: int, geo, first: bool):
    """View k of a pair as the refinement sees it: network-resolution photo, K, pose, and the pair's metric
    triangulated points (depth in camera k, network pixels) when the pose came from the matches."""
    from plana3r_core.twoview.refine import RefineView

    prims = run.view_prims[k]
    view = RefineView(
        image=((run.tensors[k] + 1) / 2).to(prims.centers), K=run.K_net[k].to(prims.centers),
        T_cam_from_1=invert_pose(run.T_1_from[k]).to(prims.centers), prims=prims,
    )  # fmt: skip
    if geo.points_1 is None or not geo.scale_confidence:
        return view
    px, z = _pair_points(run, k, geo, first)
    view.target_px = torch.from_numpy(px).to(prims.centers)
    view.target_z = torch.from_numpy(z).to(prims.centers)
    view.target_weight = float(geo.scale_confidence)
    return view


def _refine(run: _Run) -> None:
    """Test-time plane refinement of both views' primitives of every pair (options.refine)."""
    if not run.options.refine or run.n == 1:
        return
    from plana3r_core.twoview.refine import refine_pair

    with run.stages.timed("refine"):
        for n, (a, b) in enumerate(run.pairs):
            if not _refinable(run, n):  # the photos would be compared through a pose that is not theirs
                continue  # (the network's): the refinement would move the planes wrongly
            va, vb = (_refine_view(run, k, run.twoview[n], first) for k, first in ((a, True), (b, False)))
            run.view_prims[a], run.view_prims[b], _ = refine_pair(va, vb, backend=run.render_backend)
            run.stages.report("twoview", 0.5 + 0.5 * (n + 1) / len(run.pairs))


def _gravity(run: _Run) -> None:
    """Gravity and the room's axes from the photos' lines (options.gravity; plana3r_core.room.gravity): each
    view's LSD segments through its uploaded K, rotated into view 1 by T_1_from_k; the floor in the matches
    (pair (0, 1)) and the network's primitives (all views, view 1's frame) are checks and fall-backs."""
    if not run.options.gravity:
        return
    from plana3r_core.room.gravity import GravityInputs, estimate_gravity
    from plana3r_core.room.lines import detect_segments

    with run.stages.timed("gravity"):
        segments = [detect_segments(im, run.k_uploaded(k)) for k, im in enumerate(run.images)]
        prims = Primitives.cat([p for p in run.view_prims if p is not None])
        fl = run.floor
        inputs = GravityInputs(
            segments, [T[:3, :3].double().cpu().numpy() for T in run.T_1_from],
            floor_normal=None if fl is None else np.asarray(fl.normal, np.float64),
            floor_height_m=None if fl is None else float(fl.height_m),
            network_normals=prims.normals.double().cpu().numpy(),
            network_areas=(4 * prims.radii[:, 0] * prims.radii[:, 1]).double().cpu().numpy(),
        )  # fmt: skip
        run.gravity = estimate_gravity(inputs)
        run.gravity.extras["inputs"] = inputs  # what it was computed from (evaluation, research probes)


def _snap(run: _Run) -> None:
    """Primitives snapped to the room's axes (options.snap; plana3r_core.room.snap, docs/planes.md): every
    view's primitive whose normal lies within the angle of up or a horizontal room axis of the scene's gravity
    takes it, turned about its centre (its depth along its ray kept); `_render` then draws the snapped ones.
    Nothing is snapped without a gravity the photos decided (source "none")."""
    if not run.options.snap.enabled:
        return
    from plana3r_core.room.snap import snap_primitives

    gravity = getattr(run, "gravity", None)
    with run.stages.timed("snap"):
        total: dict = {}
        for k, prims in enumerate(run.view_prims):
            if prims is None:
                continue
            run.view_prims[k], report = snap_primitives(prims, gravity, run.options.snap.angle_deg)
            for key, v in report.summary().items():
                total[key] = total.get(key, 0) + v if isinstance(v, int) and not isinstance(v, bool) else v
    if gravity is not None:
        gravity.extras["snap"] = total


def _render(run: _Run) -> list[ViewResult]:
    """Each view's own primitives into its own camera, at the uploaded resolution."""
    from plana3r_core.render import render_primitives

    views: list[ViewResult] = []
    offsets = np.cumsum([0] + [len(p) for p in run.view_prims])
    with run.stages.timed("render"):
        for k, (im, g) in enumerate(zip(run.images, run.geos, strict=True)):
            H, W = im.shape[:2]
            K_up = run.k_uploaded(k)
            prims = run.view_prims[k]
            T_cam_from_1 = invert_pose(run.T_1_from[k]).to(prims.centers)
            r = render_primitives(
                prims.centers, prims.quats, prims.radii, torch.from_numpy(K_up).to(prims.centers),
                T_cam_from_1, H, W, backend=run.render_backend,
            )  # fmt: skip
            prim_id = r.prim_id.cpu().numpy()
            extras = {
                "K_network": run.K_net[k].double().cpu().numpy(),
                "network_size": g.network_size,
                "prim_id": np.where(prim_id >= 0, prim_id + offsets[k], -1),
                "intrinsics_source": run.sources[k],
            }
            if k > 0 and run.twoview:
                extras["twoview"] = run.twoview[k - 1].summary()
                extras["twoview_matches"] = run.twoview[k - 1].inlier_matches()  # pair (k-1, k); exports
            if run.bundle is not None and run.bundle.reprojection_error_px:  # N-view bundle adjustment
                extras["reprojection_error_px"] = run.bundle.reprojection_error_px[k]
                extras["track_count"] = run.bundle.track_count[k]
            if k in run.focal:  # focal length from the matches (the view's K was the prior)
                extras["focal_estimate"] = run.focal[k]
            if k in run.shape:  # depth shape from the matches
                extras["depth_shape"] = run.shape[k]
            views.append(
                ViewResult(
                    index=k, width=W, height=H, K=K_up, T_1_from_k=run.T_1_from[k].cpu().numpy(), image=im,
                    depth=r.depth.float().cpu().numpy(),
                    normal=r.normal.permute(1, 2, 0).float().cpu().numpy(),
                    alpha=r.alpha.float().cpu().numpy(), num_primitives=len(prims), extras=extras,
                )
            )  # fmt: skip
            run.stages.report("primitives", 0.5 + 0.5 * (k + 1) / run.n)
    return views


@torch.no_grad()  # not inference_mode: callers may edit or differentiate the returned tensors
def reconstruct(
    images: Sequence[np.ndarray],
    intrinsics: Sequence[np.ndarray] | np.ndarray | None,
    model: nn.Module,
    options: ReconstructOptions | None = None,
    progress: Progress | None = None,
    *,
    render_backend: str | None = None,
    max_output_side: int | None = MAX_OUTPUT_SIDE,
    intrinsics_source: Sequence[str] | None = None,
) -> Reconstruction:
    """Reconstruct the scene seen by `images` (uint8 RGB [H, W, 3], as uploaded; N >= 1).

    intrinsics: one 3x3 K per image in uploaded pixels (or one K for all), or None: a FoV model (v2)
    predicts it, any other model uses the prior (a 26 mm-equivalent camera, `plana3r_core.inputs.photo`); a
    FoV model also takes None for single views.  Files: `inputs.photo.load_photo` + `photo_intrinsics` give
    the upright pixels and the K from EXIF.
    intrinsics_source: per view "given" | "exif" | "prior" | "matches" | "network" (stored as
    `ViewResult.extras["intrinsics_source"]`); None: "given" for a K passed, "prior" / "network" otherwise.
    The views marked "prior" get a focal length from the matches (`options.focal_from_matches`,
    docs/twoview.md).
    model: a Plana3R module (its device is used).  progress(stage, fraction) is called for the stages
    preprocess, encode, decode, primitives, twoview (matching, poses, refinement; N > 1) and merge, segment
    (when the planes module runs).
    render_backend: the renderer backend of every render, the views' and the planes' id renders
    (`plana3r_core.render.render_primitives`'s `backend`; None = compiled).
    max_output_side: long side of the per-view maps (`plana3r_core.inputs.resolution`; None = as uploaded).
    Returns poses T_1_from_k, primitives in camera 1's frame and per-view maps at the uploaded resolution
    (scaled down, with K, where the long side exceeds max_output_side).
    """
    options = options or ReconstructOptions(model=getattr(getattr(model, "config", None), "name", "tiny"))
    Ks, sources = _validate(images, intrinsics, model, intrinsics_source)
    uploaded_hw = [im.shape[:2] for im in images]
    if options.scale is not None:
        options.scale.check_views([(w, h) for h, w in uploaded_hw])
    bounded = [bound_view(im, K, max_output_side) for im, K in zip(images, Ks, strict=True)]
    images, Ks = [b[0] for b in bounded], [b[1] for b in bounded]
    if options.model != model.config.name:
        logger.warning(
            "options.model is %r but the loaded model is %r; using the loaded model", options.model,
            model.config.name,
        )  # fmt: skip
    param = next(model.parameters())
    run = _Run(images, Ks, sources, model, options, _Stages(progress, param.device), render_backend,
               param.device, param.dtype, uploaded_hw=uploaded_hw)  # fmt: skip
    steps = (_focal, _preprocess, _encode, _decode, _heads, _twoview, _bundle, _floor_scale, _scale, _shape,
             _refine, _gravity, _snap)  # fmt: skip
    for step in steps:
        step(run)
    recon = Reconstruction(
        model=model.config.name,
        views=_render(run),
        primitives=Primitives.cat([p for p in run.view_prims if p is not None]).to("cpu"),
        timings_ms=run.stages.timings_ms,
        floor=run.floor,
        floor_scale=run.floor_scale,
        scale=run.scale,
        gravity=run.gravity,
    )
    recon.bundle = run.bundle.summary() if run.bundle is not None else None
    return build_planes(recon, options, progress, backend=render_backend)
