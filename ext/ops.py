"""Python face of the compiled rasterizer op (`torch.ops.plana3r.rasterize_fwd` / `rasterize_bwd`).

`rasterize` has the same signature and semantics as `plana3r_ext.reference.rasterize_reference`.  The
camera-frame transform (quaternion -> axes, world -> camera) runs in torch, so autograd carries gradients
through it; the op itself takes camera-frame centres and axes, and its backward is attached with
`torch.library.register_autograd` (so direct `torch.ops.plana3r.rasterize_fwd` callers get gradients too).
The first call builds/loads the native library (`plana3r_ext.loader.load`).
"""

from __future__ import annotations

import threading

import torch
from plana3r_ext.common import RasterOutput, camera_frames, intrinsics_tuple
from torch import Tensor

_registered = False
_fwd_handle: tuple[object, bool] | None = None
_reg_lock = threading.Lock()


def _op_handles() -> tuple[object, bool]:
    """(torch.ops.plana3r.rasterize_fwd.default, has_cuda) after the first successful load; cached."""
    global _fwd_handle
    if _fwd_handle is None:
        from plana3r_ext.loader import load

        load()
        _fwd_handle = (torch.ops.plana3r.rasterize_fwd.default, bool(torch.ops.plana3r.has_cuda()))
    return _fwd_handle


def rasterize(
    centers: Tensor,  # [P, 3] world
    quats_wxyz: Tensor,  # [P, 4]
    radii: Tensor,  # [P, 2]
    K: Tensor,  # [3, 3]
    T_cam_from_world: Tensor,  # [4, 4]
    height: int,
    width: int,
    *,
    lambda_edge: float = 1500.0,
    features: Tensor | None = None,  # [P, C]
    hard: bool = False,
    intrinsics: tuple[float, float, float, float] | None = None,
) -> RasterOutput:
    """Render with the compiled op (CPU or CUDA by the tensors' device).

    `intrinsics` = (fx, fy, cx, cy) of K as Python floats when the caller already has them on the host
    (`render_primitives` does, from its input checks); otherwise they are read from K here.
    """
    fwd, has_cuda = _op_handles()
    if centers.is_cuda and not has_cuda:
        from plana3r_ext.loader import ExtensionBuildError

        raise ExtensionBuildError(
            "the plana3r native extension was built without CUDA (torch without CUDA, or no CUDA toolkit "
            "found); CUDA tensors cannot be rendered with the compiled backend"
        )
    dtype = centers.dtype
    T = T_cam_from_world if T_cam_from_world.dtype == dtype else T_cam_from_world.to(dtype)
    c, frames = camera_frames(centers, quats_wxyz, T)  # both contiguous, frames rows a_x, a_y, n
    feats = c.new_zeros(c.shape[0], 0) if features is None else features
    if not feats.is_contiguous():
        feats = feats.contiguous()
    if not radii.is_contiguous():
        radii = radii.contiguous()
    fx, fy, cx, cy = intrinsics_tuple(K) if intrinsics is None else intrinsics
    need_backward = torch.is_grad_enabled() and (
        c.requires_grad or frames.requires_grad or radii.requires_grad or feats.requires_grad
    )
    depth, alpha, normal, median, prim_id, feats_out, _, _ = fwd(
        c, frames, radii, feats, fx, fy, cx, cy, int(height), int(width), float(lambda_edge), bool(hard),
        need_backward,
    )  # fmt: skip
    return RasterOutput(depth, alpha, normal, median, prim_id, feats_out if features is not None else None)


def _setup_context(ctx, inputs, output) -> None:
    means, frames, radii, features, fx, fy, cx, cy, height, width, lam, hard, _need_backward = inputs
    _, _, _, _, prim_id, _, n_contrib, contrib = output
    ctx.save_for_backward(means, frames, radii, features, n_contrib, contrib, prim_id)
    ctx.set_materialize_grads(False)  # unused outputs (ids, the contributor buffer) would get 23 MB of zeros
    ctx.scalars = (fx, fy, cx, cy, height, width, lam, hard)


def _backward(ctx, g_depth, g_alpha, g_normal, g_median, _g_id, g_feat, _g_n, _g_c):
    means, frames, radii, features, n_contrib, contrib, prim_id = ctx.saved_tensors
    fx, fy, cx, cy, height, width, lam, hard = ctx.scalars

    def dense(g: Tensor | None, shape: tuple[int, ...]) -> Tensor:
        return means.new_zeros(shape) if g is None else g.contiguous()

    H, W = height, width
    gm, gf, gr, gfe = torch.ops.plana3r.rasterize_bwd(
        means, frames, radii, features, fx, fy, cx, cy, H, W, lam, hard, n_contrib, contrib, prim_id,
        dense(g_depth, (H, W)), dense(g_alpha, (H, W)), dense(g_normal, (3, H, W)), dense(g_median, (H, W)),
        dense(g_feat, (features.shape[1], H, W)),
    )  # fmt: skip
    return gm, gf, gr, gfe, None, None, None, None, None, None, None, None, None


def _fake_fwd(means, frames, radii, features, fx, fy, cx, cy, height, width, lam, hard, need_backward):
    from plana3r_ext.common import MAX_CONTRIBUTORS

    H, W = height, width
    e = lambda *s, dtype=means.dtype: means.new_empty(s, dtype=dtype)  # noqa: E731
    return (
        e(H, W), e(H, W), e(3, H, W), e(H, W), e(H, W, dtype=torch.int64), e(features.shape[1], H, W),
        e(H if need_backward else 0, W if need_backward else 0, dtype=torch.int32),
        e(MAX_CONTRIBUTORS if need_backward else 0, H, W, dtype=torch.int32),
    )  # fmt: skip


def _fake_bwd(means, frames, radii, features, *_rest):
    return (
        means.new_empty(means.shape),
        frames.new_empty(frames.shape),
        radii.new_empty(radii.shape),
        (features.new_empty(features.shape)),
    )


def register_autograd() -> None:
    """Attach the backward (and a fake kernel for torch.compile) to the loaded op; idempotent."""
    global _registered
    with _reg_lock:
        if _registered:
            return
        torch.library.register_autograd("plana3r::rasterize_fwd", _backward, setup_context=_setup_context)
        torch.library.register_fake("plana3r::rasterize_fwd", _fake_fwd)
        torch.library.register_fake("plana3r::rasterize_bwd", _fake_bwd)
        _registered = True
