"""Images in, `Reconstruction` out: preprocessing, the network on adjacent pairs, pose chaining, primitives in
camera 1's frame, per-view rendered depth / normal / alpha at the uploaded resolution, then (when the planes
module is present) merge + segmentation.

N views are processed as the pairs (0, 1), (1, 2), ..., (N-2, N-1) ("pairwise chaining", as published): each
pair gives T_i_from_{i+1}, chained into T_1_from_k.  Every image is encoded once; the pairs are decoded in one
batch (per network size).  Primitives: pair (0, 1) contributes both views' primitives, every later pair only
its second view's (the published demo keeps both views of every pair, so interior views were predicted twice
and only reconciled by the merge).  A single image is run as the pair (image, image) and keeps view 1's
primitives.
"""

from __future__ import annotations

import importlib.util
import logging
import time
from collections.abc import Callable, Sequence
from contextlib import contextmanager

import numpy as np
import torch
from torch import Tensor, nn

from plana3r_core.geometry import invert_pose
from plana3r_core.options import ReconstructOptions
from plana3r_core.preprocess import Geometry, check_image, check_intrinsics, prepare_image
from plana3r_core.primitives import Primitives
from plana3r_core.reconstruction import Reconstruction, ViewResult
from plana3r_core.resolution import MAX_OUTPUT_SIDE, bound_view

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

    @contextmanager
    def timed(self, name: str):
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)
        t0 = time.perf_counter()
        yield
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)
        self.timings_ms[name] = self.timings_ms.get(name, 0.0) + (time.perf_counter() - t0) * 1e3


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
    preprocess, encode, decode, primitives (and merge, segment when the planes module runs).
    render_backend: the renderer backend of every render, the views' and the planes' id renders
    (`plana3r_core.render.render_primitives`'s `backend`; None = compiled).
    max_output_side: long side of the per-view maps (`plana3r_core.resolution`; None = as uploaded).
    Returns poses T_1_from_k, primitives in camera 1's frame and per-view maps at the uploaded resolution.
    """
    from plana3r_core.render import render_primitives

    options = options or ReconstructOptions(model=getattr(getattr(model, "config", None), "name", "tiny"))
    Ks = _validate(images, intrinsics, model)
    bounded = [bound_view(im, K, max_output_side) for im, K in zip(images, Ks, strict=True)]
    images, Ks = [b[0] for b in bounded], [b[1] for b in bounded]
    cfg = model.config
    if options.model != cfg.name:
        logger.warning(
            "options.model is %r but the loaded model is %r; using the loaded model", options.model, cfg.name
        )
    device = next(model.parameters()).device
    dtype = next(model.parameters()).dtype
    stages = _Stages(progress, device)
    N = len(images)

    # ---- preprocess
    stages.report("preprocess", 0.0)
    with stages.timed("preprocess"):
        tensors: list[Tensor] = []
        geos: list[Geometry] = []
        for i, im in enumerate(images):
            t, g = prepare_image(im, cfg.long_side, cfg.patch_size)
            tensors.append(t)
            geos.append(g)
            stages.report("preprocess", (i + 1) / N)
        K_net = [
            None if K is None else torch.from_numpy(g.intrinsics_to_network(K)).to(device, dtype)
            for K, g in zip(Ks, geos, strict=True)
        ]

    # ---- encode every image once (batched per network size)
    stages.report("encode", 0.0)
    feats: list[tuple[Tensor, Tensor, tuple[int, int]]] = [None] * N  # type: ignore[list-item]
    with stages.timed("encode"):
        groups = _group_by_shape([tuple(t.shape) for t in tensors])
        done = 0
        for idx in groups.values():
            f, pos, grid = model.encode(torch.stack([tensors[i] for i in idx]).to(device, dtype))
            for j, i in enumerate(idx):
                feats[i] = (f[j : j + 1], pos[j : j + 1], grid)
            done += len(idx)
            stages.report("encode", done / N)

    # ---- decode adjacent pairs (batched per pair of network sizes)
    pairs = [(i, i + 1) for i in range(N - 1)] if N > 1 else [(0, 0)]
    stages.report("decode", 0.0)
    decoded: dict[tuple[int, int], tuple[Tensor, Tensor]] = {}
    with stages.timed("decode"):
        groups = _group_by_shape([(feats[a][2], feats[b][2]) for a, b in pairs])
        done = 0
        for idx in groups.values():
            sel = [pairs[k] for k in idx]
            d1, d2 = model.decode(
                torch.cat([feats[a][0] for a, _ in sel]),
                torch.cat([feats[a][1] for a, _ in sel]),
                torch.cat([feats[b][0] for _, b in sel]),
                torch.cat([feats[b][1] for _, b in sel]),
            )
            for j, p in enumerate(sel):
                decoded[p] = (d1[j : j + 1], d2[j : j + 1])
            done += len(idx)
            stages.report("decode", done / len(pairs))

    # ---- heads, HPPA, pose chaining
    stages.report("primitives", 0.0)
    T_1_from = [torch.eye(4, dtype=torch.float64, device=device)]
    pair_poses: list[Tensor] = []
    view_prims: list[Primitives | None] = [None] * N
    view_K_net: list[Tensor | None] = list(K_net)
    with stages.timed("heads"):
        for n, (a, b) in enumerate(pairs):
            d1, d2 = decoded[(a, b)]
            out = model.predict(
                d1, d2, feats[a][2], feats[b][2],
                None if K_net[a] is None else K_net[a][None],
                None if K_net[b] is None else K_net[b][None],
                g_th=options.g_th,
            )  # fmt: skip
            if N > 1:
                pair_poses.append(out["pose"]["T_1_from_2"][0].to(torch.float64))
                T_1_from = chain_poses(pair_poses)
            keep = [(0, a), (1, b)] if n == 0 and N > 1 else [(0, a)] if N == 1 else [(1, b)]
            for v, k in keep:
                prims = out["views"][v]["primitives"][0]
                prims.view = torch.full_like(prims.view, k)
                view_prims[k] = prims.transformed(T_1_from[a].to(prims.centers), new_frame=0) if a else prims
                if view_K_net[k] is None:
                    view_K_net[k] = out["views"][v]["K"][0]
    stages.report("primitives", 0.5)

    # ---- render each view's own primitives into its own camera, at the uploaded resolution
    views: list[ViewResult] = []
    offsets = np.cumsum([0] + [len(p) for p in view_prims])
    with stages.timed("render"):
        for k, (im, g) in enumerate(zip(images, geos, strict=True)):
            H, W = im.shape[:2]
            K_up = (
                Ks[k] if Ks[k] is not None else g.intrinsics_to_uploaded(view_K_net[k].double().cpu().numpy())
            )
            prims = view_prims[k]
            T_cam_from_1 = invert_pose(T_1_from[k]).to(prims.centers)
            r = render_primitives(
                prims.centers, prims.quats, prims.radii, torch.from_numpy(K_up).to(prims.centers),
                T_cam_from_1, H, W, backend=render_backend,
            )  # fmt: skip
            prim_id = r.prim_id.cpu().numpy()
            views.append(
                ViewResult(
                    index=k,
                    width=W,
                    height=H,
                    K=K_up,
                    T_1_from_k=T_1_from[k].cpu().numpy(),
                    image=im,
                    depth=r.depth.float().cpu().numpy(),
                    normal=r.normal.permute(1, 2, 0).float().cpu().numpy(),
                    alpha=r.alpha.float().cpu().numpy(),
                    num_primitives=len(prims),
                    extras={
                        "K_network": view_K_net[k].double().cpu().numpy(),
                        "network_size": g.network_size,
                        "prim_id": np.where(prim_id >= 0, prim_id + offsets[k], -1),
                    },
                )
            )
            stages.report("primitives", 0.5 + 0.5 * (k + 1) / N)

    recon = Reconstruction(
        model=cfg.name,
        views=views,
        primitives=Primitives.cat([p for p in view_prims if p is not None]).to("cpu"),
        timings_ms=stages.timings_ms,
    )
    if importlib.util.find_spec("plana3r_core.planes") is not None:
        from plana3r_core.planes import build_planes

        recon = build_planes(recon, options, progress, backend=render_backend)
    return recon
