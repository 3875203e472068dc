"""Images in, `Reconstruction` out, as a list of named steps (`reconstruct`):

    validate -> preprocess -> encode -> decode -> heads -> twoview -> scale -> refine -> render -> planes

N views are processed as the pairs (0, 1), (1, 2), ..., (N-2, N-1) ("pairwise chaining", as published): each
pair gives T_i_from_{i+1}, chained into T_1_from_k.  Every image is encoded once; the pairs are decoded in one
batch (per network size).  `heads` runs the network's heads per pair (its pose, both views' primitives).
`twoview` (plana3r_core.twoview, docs/twoview.md) replaces each pair's pose by the one from image matches with
the network's metric scale (or keeps the network's, by `options.pose` and the degeneracy rules) and moves the
pair's second view's primitives onto that pose (re-registration) before chaining.  `scale` applies the
user's scale hint (`options.scale`, plana3r_core.scaling): one factor for the poses and the primitives
together, or the device's poses.  `refine` optimises the primitives against both photos of every pair whose
pose came from the matches or the device (`options.refine`).
Primitives: pair (0, 1) contributes both views' primitives, every later pair only its second view's.  A
single image is run as the pair (image, image) and keeps view 1's primitives (no two-view stage).  `render`
draws every view's own primitives into its own camera at the uploaded resolution; then (when the planes
module is present) merge + segmentation.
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

from plana3r_core.geometry import invert_pose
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
    scale: SceneScale = field(default_factory=SceneScale)  # the scene's metric scale (_scale)
    uploaded_hw: list[tuple[int, int]] = field(default_factory=list)  # (H, W) as uploaded, before bounding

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


def _validate(images: Sequence[np.ndarray], intrinsics, model: nn.Module) -> list[np.ndarray | None]:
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
    if intrinsics is None:
        if not model.config.predicts_fov:
            raise ValueError(
                f"model {model.config.name!r} needs intrinsics (it does not predict its field of view)"
            )
        return [None] * len(images)
    if isinstance(intrinsics, np.ndarray) and intrinsics.shape == (3, 3):
        intrinsics = [intrinsics] * len(images)  # one K for all views
    if len(intrinsics) != len(images):
        raise ValueError(f"got {len(intrinsics)} intrinsics for {len(images)} images (one 3x3 K per image)")
    return [
        check_intrinsics(K, im.shape[0], im.shape[1], i)
        for i, (K, im) in enumerate(zip(intrinsics, images, strict=True))
    ]


def chain_poses(pair_poses: Sequence[Tensor]) -> list[Tensor]:
    """Adjacent-pair poses [T_1_from_2, T_2_from_3, ...] ([4, 4] each) -> [I, T_1_from_2, T_1_from_3, ...]."""
    if not pair_poses:
        raise ValueError("chain_poses needs at least one pair pose")
    out = [torch.eye(4, dtype=pair_poses[0].dtype, device=pair_poses[0].device)]
    for T in pair_poses:
        out.append(out[-1] @ T)
    return out


def _group_by_shape(items: Sequence[tuple[int, ...]]) -> dict[tuple[int, ...], list[int]]:
    groups: dict[tuple[int, ...], list[int]] = {}
    for i, key in enumerate(items):
        groups.setdefault(key, []).append(i)
    return groups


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
    from plana3r_core.render import render_primitives
    from plana3r_core.twoview.scale import DepthMap

    h, w = run.geos[k].network_size
    r = render_primitives(prims.centers, prims.quats, prims.radii, run.K_net[k].to(prims.centers),
                          T_cam_from_pair.to(prims.centers), h, w, backend=run.render_backend)  # fmt: skip
    depth = torch.where(r.alpha > 0.5, r.depth / r.alpha.clamp_min(1e-6), torch.zeros_like(r.depth))
    return DepthMap(depth.double().cpu().numpy(), run.geos[k].affine)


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
                            h.T_net.cpu().numpy(), *depths, mode=run.options.pose)  # fmt: skip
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


def _locate(run: _Run, k: int, pixels: np.ndarray):
    """3D points (camera k, current scale) under uploaded pixels of view k, on the planes drawn there, each
    corrected by the matched points around it (plana3r_core.scaling.point_on_plane, match_correction)."""
    from plana3r_core.render import render_primitives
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
    if isinstance(X, str) or not run.twoview:
        return X
    first = k < len(run.twoview)  # view k is view a of pair k, else view b of pair k - 1
    geo = run.twoview[k if first else k - 1]
    if geo.points_1 is None:
        return X
    P = geo.points_1 if first else (geo.points_1 - geo.T_1_from_2[:3, 3]) @ geo.T_1_from_2[:3, :3]
    tri_px = (np.c_[geo.pixels_1 if first else geo.pixels_2, np.ones(len(P))] @ A.T)[:, :2]
    depth = torch.where(r.alpha > 0.5, r.depth / r.alpha.clamp_min(1e-6), torch.zeros_like(r.depth))
    return X * match_correction(px, tri_px, P[:, 2], depth.double().cpu().numpy())[:, None]


def _scale(run: _Run) -> None:
    """The user's scale hint (options.scale) on the poses and primitives at once (plana3r_core.scaling)."""
    from plana3r_core import scaling

    if run.options.scale is None:
        run.scale = scaling.scene_scale(None, [g.T_1_from_2 for g in run.twoview], run.twoview)
        return
    with run.stages.timed("scale_hint"):
        pair_T = [g.T_1_from_2 for g in run.twoview]
        run.scale = sc = scaling.scene_scale(run.options.scale, pair_T, run.twoview,
                                             lambda k, px: _locate(run, k, px))  # fmt: skip
        if sc.source == scaling.NETWORK:
            return
        new_pairs, run.T_1_from, run.view_prims = scaling.rescale(pair_T, run.T_1_from, run.view_prims, sc)
        checks = {tuple(c["pair"]): c["contradicted"] for c in sc.pose_checks}
        factors = sc.factors(len(pair_T))
        for a, geo in enumerate(run.twoview):  # pair (a, a + 1): its refinement targets follow
            Ka, Kb = run.k_uploaded(a), run.k_uploaded(a + 1)
            scaling.rescale_pair_targets(geo, new_pairs[a], factors[a], Ka, Kb, sc.given_poses,
                                         checks.get((a, a + 1), False))  # fmt: skip


def _refinable(run: _Run, n: int) -> bool:
    """Whether pair n's photos may be compared through its pose: one from the matches, or the device's
    (unless the photos contradict it)."""
    from plana3r_core.twoview import SOURCE_MATCHES

    if run.scale.given_poses:
        return not run.scale.pose_checks[n]["contradicted"]
    return run.twoview[n].pose_source == SOURCE_MATCHES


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
    X = (
        geo.points_1
        if first
        else geo.points_1 @ geo.T_1_from_2[:3, :3] - geo.T_1_from_2[:3, 3] @ geo.T_1_from_2[:3, :3]
    )
    px = np.c_[geo.pixels_1 if first else geo.pixels_2, np.ones(len(X))] @ run.geos[k].affine.T
    view.target_px = torch.from_numpy(px[:, :2]).to(prims.centers)
    view.target_z = torch.from_numpy(X[:, 2]).to(prims.centers)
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
            }
            if k > 0 and run.twoview:
                extras["twoview"] = run.twoview[k - 1].summary()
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
) -> Reconstruction:
    """Reconstruct the scene seen by `images` (uint8 RGB [H, W, 3], as uploaded; N >= 1).

    intrinsics: one 3x3 K per image in uploaded pixels (or one K for all), or None for a FoV model (v2).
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
    Ks = _validate(images, intrinsics, model)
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
    run = _Run(images, Ks, model, options, _Stages(progress, param.device), render_backend, param.device,
               param.dtype, uploaded_hw=uploaded_hw)  # fmt: skip
    for step in (_preprocess, _encode, _decode, _heads, _twoview, _scale, _refine):
        step(run)
    recon = Reconstruction(
        model=model.config.name,
        views=_render(run),
        primitives=Primitives.cat([p for p in run.view_prims if p is not None]).to("cpu"),
        timings_ms=run.stages.timings_ms,
        scale=run.scale,
    )
    return build_planes(recon, options, progress, backend=render_backend)
