"""Public render API: draw planar primitives (rectangles) into a pinhole view.

    out = render_primitives(centers, quats_wxyz, radii, K, T_cam_from_world, H, W)
    out.depth, out.alpha, out.median_depth   # [H, W]
    out.normal                               # [3, H, W] camera frame, sum of w * n (not renormalised)
    out.prim_id                              # [H, W] int64, max-weight contributor, -1 where none
    alpha_normalised_depth(out)              # [H, W] depth / alpha where alpha > 0.5, else 0
    out.features                             # [C, H, W] when `features` [P, C] is given

Backends: "compiled" (the native op in `plana3r_ext`, CPU/OpenMP or CUDA, built on first use) and
"reference" (pure PyTorch, the test oracle).  `backend=None` means compiled; when it cannot be built the
call raises `plana3r_ext.loader.ExtensionBuildError` (there is no silent slow fallback).

Importing this module does not build or load the native extension.  Semantics, deviations from the
published PlanarSplatting kernel and the gradient convention are in docs/renderer.md.
"""

from __future__ import annotations

import math
from typing import Literal

import torch
from plana3r_ext.common import RasterOutput
from torch import Tensor

Backend = Literal["reference", "compiled"]


# The output type is the kernel package's (one definition for both backends and this API):
# depth, alpha, normal, median_depth, prim_id, features -- see plana3r_ext.common.RasterOutput.
RenderOutput = RasterOutput

MIN_ALPHA = 0.5  # a pixel with less rendered coverage has no depth (alpha_normalised_depth)


def alpha_normalised_depth(out: RenderOutput, min_alpha: float = MIN_ALPHA) -> Tensor:
    """The depth of the surface drawn at each pixel: out.depth (the alpha-weighted sum) / out.alpha where
    alpha > min_alpha, 0 elsewhere.  Differentiable in out.depth and out.alpha (the mask is not)."""
    valid = out.alpha.detach() > min_alpha
    return torch.where(valid, out.depth / out.alpha.clamp_min(1e-6), torch.zeros_like(out.depth))


def _check_tensor(name: str, t: object, shape: tuple[int | None, ...]) -> Tensor:
    if not isinstance(t, Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(t).__name__}")
    if t.dim() != len(shape) or any(s is not None and s != g for s, g in zip(shape, t.shape, strict=True)):
        want = "[" + ", ".join("*" if s is None else str(s) for s in shape) + "]"
        raise ValueError(f"{name} must have shape {want}, got {list(t.shape)}")
    if not t.is_floating_point():
        raise TypeError(f"{name} must be a floating-point tensor, got {t.dtype}")
    return t


def render_primitives(
    centers: Tensor,  # [P, 3] world frame, metres
    quats_wxyz: Tensor,  # [P, 4] (w, x, y, z); normalised inside
    radii: Tensor,  # [P, 2] half-extents along the local x and y axes (metres, >= 0)
    K: Tensor,  # [3, 3] pinhole intrinsics, pixels; pixel centres at integer coordinates
    T_cam_from_world: Tensor,  # [4, 4] maps world points into the OpenCV camera frame
    height: int,
    width: int,
    *,
    lambda_edge: float = 1500.0,
    features: Tensor | None = None,  # [P, C] per-primitive features
    hard: bool = False,
    backend: Backend | None = None,
) -> RenderOutput:
    """Render P rectangles (centre, orientation, half-extents) into an H x W view.

    Differentiable in `centers`, `quats_wxyz`, `radii` and `features` (and in `T_cam_from_world`, which
    is applied in torch before the op).  float32 and float64 are supported; all tensors must share one
    device.  `hard=True` makes `features` the features of the max-weight contributor (an id render) instead
    of the weighted blend; it changes nothing else.
    """
    P = centers.shape[0] if isinstance(centers, Tensor) and centers.dim() == 2 else None
    _check_tensor("centers", centers, (None, 3))
    _check_tensor("quats_wxyz", quats_wxyz, (P, 4))
    _check_tensor("radii", radii, (P, 2))
    _check_tensor("K", K, (3, 3))
    _check_tensor("T_cam_from_world", T_cam_from_world, (4, 4))
    if features is not None:
        _check_tensor("features", features, (P, None))
        if features.shape[1] == 0:
            raise ValueError("features must have at least one channel, got shape [P, 0]")
    dtype, device = centers.dtype, centers.device
    if dtype not in (torch.float32, torch.float64):
        raise TypeError(f"centers must be float32 or float64, got {dtype}")
    others = {"quats_wxyz": quats_wxyz, "radii": radii, "features": features}
    for name, t in others.items():
        if t is not None and (t.dtype != dtype or t.device != device):
            raise ValueError(f"{name} must match centers ({dtype}, {device}), got ({t.dtype}, {t.device})")
    for name, t in (("K", K), ("T_cam_from_world", T_cam_from_world)):
        if t.device != device:
            raise ValueError(f"{name} must be on {device}, got {t.device}")
    for name, v in (("height", height), ("width", width)):
        if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
            raise ValueError(f"{name} must be a positive int, got {v!r}")
    if not (isinstance(lambda_edge, (int, float)) and math.isfinite(lambda_edge) and lambda_edge > 0):
        raise ValueError(f"lambda_edge must be a finite positive number, got {lambda_edge!r}")
    if not isinstance(hard, bool):
        raise TypeError(f"hard must be a bool, got {type(hard).__name__}")
    if backend not in (None, "reference", "compiled"):
        raise ValueError(f"backend must be 'reference', 'compiled' or None, got {backend!r}")
    intrinsics = _check_values(centers, quats_wxyz, radii, K, T_cam_from_world)

    args = (centers, quats_wxyz, radii, K, T_cam_from_world, height, width)
    kwargs = {"lambda_edge": float(lambda_edge), "features": features, "hard": hard}
    if backend == "reference":
        from plana3r_ext.reference import rasterize_reference

        return rasterize_reference(*args, **kwargs)
    from plana3r_ext.ops import rasterize

    return rasterize(*args, **kwargs, intrinsics=intrinsics)


@torch.no_grad()
def _check_values(
    centers: Tensor, quats: Tensor, radii: Tensor, K: Tensor, T: Tensor
) -> tuple[float, float, float, float]:
    """Finite inputs, non-negative radii, non-degenerate quaternions and a usable K (one host transfer).

    Returns K's (fx, fy, cx, cy) as Python floats (the compiled op takes them so).  Few tensor ops (each
    costs ~10 us on a CPU, next to a few-ms render): the three [P, *] inputs share a dtype and are checked
    as one flat copy by its min and max (NaN propagates, so both are finite iff every value is); the radii
    and quaternion norms by their minima; K and T travel to the host with these and are checked there.
    """
    if centers.shape[0]:
        flat = torch.cat([centers.reshape(-1), quats.reshape(-1), radii.reshape(-1)])
        lo, hi = torch.aminmax(flat)
        norm_min = torch.linalg.vector_norm(quats, dim=-1).amin()  # = quats.norm(dim=-1), no Python wrapper
        stats = torch.stack([lo, hi, radii.amin(), norm_min])
    else:
        stats = centers.new_tensor([0.0, 0.0, 0.0, 1.0])
    host = torch.cat([stats, K.detach().reshape(-1), T.detach().reshape(-1)]).tolist()  # dtypes promote
    lo, hi, radii_min, norm_min = host[:4]
    k, t = host[4:13], host[13:]
    fx, fy = k[0], k[4]
    checks = [
        math.isfinite(lo) and math.isfinite(hi),
        radii_min >= 0,
        norm_min > 1e-8,
        all(math.isfinite(v) for v in k) and fx > 0 and fy > 0,
        k[1] == 0 and k[3] == 0 and k[6] == 0 and k[7] == 0 and k[8] == 1,
        all(math.isfinite(v) for v in t),
    ]
    problems = [
        "centers, quats_wxyz and radii must be finite",
        "radii must be >= 0",
        "every quaternion must have a non-zero norm",
        "K must be finite with fx > 0 and fy > 0",
        "K must be a pinhole matrix [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (no skew)",
        "T_cam_from_world must be finite",
    ]
    bad = [msg for ok, msg in zip(checks, problems, strict=True) if not ok]
    if bad:
        raise ValueError("render_primitives: " + "; ".join(bad))
    return fx, fy, k[2], k[5]
