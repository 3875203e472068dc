"""Pieces shared by the torch reference and the compiled op: constants, output type, camera-frame setup.

The constants are duplicated as `constexpr`s in `csrc/rasterize_math.h`; `tests/render/test_render_hygiene.py`
checks that both sides agree.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import Tensor

NEAR_Z = 0.1  # a pixel's ray-plane hit nearer than this (metres, camera z) is not drawn
ALPHA_MIN = 1e-4  # contributions with alpha below this are skipped
TRANSMITTANCE_MIN = 1e-4  # compositing stops after the contributor that takes T below this
MAX_CONTRIBUTORS = 30  # at most this many contributors per pixel
TILE_SIZE = 16  # pixels per tile side in the compiled kernels (binning only; does not change the output)

# alpha = 2*sigmoid(-lambda*d) >= ALPHA_MIN  <=>  d <= EDGE_SUPPORT / lambda  (d: Chebyshev distance outside).
# So the support of a primitive is exactly the rectangle grown by EDGE_SUPPORT / lambda on every side.
EDGE_SUPPORT = math.log(2.0 / ALPHA_MIN - 1.0)  # = 9.9034...


class RasterOutput(NamedTuple):
    """What both implementations return (shapes for an H x W image, P primitives, C feature channels)."""

    depth: Tensor  # [H, W] sum of w * z (not divided by alpha)
    alpha: Tensor  # [H, W] 1 - final transmittance
    normal: Tensor  # [3, H, W] sum of w * n_cam (not renormalised)
    median_depth: Tensor  # [H, W] depth of the last contributor seen with T > 0.5 (0 if none)
    prim_id: Tensor  # [H, W] int64 index of the max-weight contributor, -1 where none
    features: Tensor | None  # [C, H, W] blended (soft) or picked (hard) features, None if not given


# The one statement of the quaternion -> rotation matrix map in this repository (`quat_to_rotmat` below and
# the renderer's fused `camera_frames` both derive from it; `plana3r_core.geometry.quat_to_rotmat` is this
# function).  R(q) - I for a unit quaternion q = (w, x, y, z) is linear in the ten products q_a q_b (a <= b,
# in the order of _PAIRS): _ROT_TERMS[3 i + j] lists (coefficient, a, b) of entry (i, j), e.g.
# R_00 = 1 - 2 (y y + z z).  For q of any norm, R(q) - I = L(q q^T) / |q|^2.
_PAIRS = ((0, 0), (0, 1), (0, 2), (0, 3), (1, 1), (1, 2), (1, 3), (2, 2), (2, 3), (3, 3))
_ROT_TERMS = (
    ((-2, 2, 2), (-2, 3, 3)), ((2, 1, 2), (-2, 0, 3)), ((2, 1, 3), (2, 0, 2)),
    ((2, 1, 2), (2, 0, 3)), ((-2, 1, 1), (-2, 3, 3)), ((2, 2, 3), (-2, 0, 1)),
    ((2, 1, 3), (-2, 0, 2)), ((2, 2, 3), (2, 0, 1)), ((-2, 1, 1), (-2, 2, 2)),
)  # fmt: skip
_basis_cache: dict[tuple[torch.dtype, torch.device], tuple[Tensor, Tensor, Tensor]] = {}


def _rot_basis(dtype: torch.dtype, device: torch.device) -> tuple[Tensor, Tensor, Tensor]:
    """(first, second, basis): index vectors of _PAIRS and the [10, 3, 3] basis with
    basis[k][j, i] = d(R(q) - I)[i, j] / d(q_a q_b) for _PAIRS[k] = (a, b) (transposed; cached)."""
    key = (dtype, device)
    hit = _basis_cache.get(key)
    if hit is None:
        # Cached tensors outlive the call: never make them inference tensors (a first call under
        # torch.inference_mode would otherwise poison every later call that autograd records).
        with torch.inference_mode(False):
            b = torch.zeros(len(_PAIRS), 3, 3, dtype=torch.float64)
            for e, terms in enumerate(_ROT_TERMS):
                for coef, qa, qb in terms:
                    b[_PAIRS.index((qa, qb)), e % 3, e // 3] = coef
            first, second = (torch.tensor(ix, device=device) for ix in zip(*_PAIRS, strict=True))
            hit = _basis_cache[key] = (first, second, b.to(device=device, dtype=dtype))
    return hit


def quat_to_rotmat(q: Tensor, eps: float = 1e-12) -> Tensor:
    """Rotation matrix of a (not necessarily unit) quaternion, element-wise from `_ROT_TERMS`.

    q: [..., 4] (w, x, y, z), normalised first (q / max(|q|, eps)) -> [..., 3, 3].  Every entry is
    [1 +] c1 q_a q_b + c2 q_c q_d with c = ±2 (scaling by 2 is exact, so this equals the textbook
    1 - 2 (y y + z z), 2 (x y - w z), ... bit for bit).  Differentiable; for many small batches of
    quaternions with a camera pose, `camera_frames` is the fused form of the same map.
    """
    u = q / q.norm(dim=-1, keepdim=True).clamp_min(eps)
    comps = u.unbind(-1)
    prod = {pair: comps[pair[0]] * comps[pair[1]] for pair in _PAIRS}
    entries = []
    for e, ((c1, a1, b1), (c2, a2, b2)) in enumerate(_ROT_TERMS):
        v = c1 * prod[(a1, b1)] + c2 * prod[(a2, b2)]
        entries.append(1 + v if e % 4 == 0 else v)  # diagonal entries e = 0, 4, 8
    return torch.stack(entries, dim=-1).reshape(*q.shape[:-1], 3, 3)


def camera_frames(centers: Tensor, quats_wxyz: Tensor, T_cam_from_world: Tensor) -> tuple[Tensor, Tensor]:
    """Centres and local frames in the camera frame, in a few fused ops (differentiable; both backends).

    Returns (c_cam [P, 3], frames [P, 3, 3] contiguous) with frames[p] = rows (a_x, a_y, n) in camera
    coordinates, i.e. (R_cw R(q_p))^T.  With R(q) = I + L(q q^T) / |q|^2 (L linear, `_ROT_TERMS`), the
    frames are one matrix product and one scaled add: frames = R_cw^T + ((q q)[P, 10] @ (L^T R_cw^T)[10, 9])
    / |q|^2; the centres are one c @ R_cw^T + t.  (About 10 tensor ops instead of ~35 for the element-wise
    quaternion-to-matrix route.)  A zero quaternion gives R(q) = I, as normalising with a clamped norm did.
    """
    R_cw = T_cam_from_world[:3, :3]
    c_cam = torch.addmm(T_cam_from_world[:3, 3], centers, R_cw.T)
    first, second, basis = _rot_basis(quats_wxyz.dtype, quats_wxyz.device)
    qq = quats_wxyz.index_select(1, first) * quats_wxyz.index_select(1, second)  # [P, 10]
    norm2 = torch.linalg.vecdot(quats_wxyz, quats_wxyz).unsqueeze(-1).clamp_min(1e-24)
    lin = torch.matmul(basis, R_cw.T).reshape(len(_PAIRS), 9)
    frames = torch.addcdiv(R_cw.T.reshape(1, 9), torch.mm(qq, lin), norm2).reshape(-1, 3, 3)
    return c_cam, frames


def to_camera_frame(centers: Tensor, quats_wxyz: Tensor, T_cam_from_world: Tensor) -> tuple[Tensor, Tensor]:
    """Centres and local axes in the camera frame (differentiable; done in torch for both backends).

    Returns (c_cam [P, 3], axes [P, 3, 3]) where axes[:, :, 0] = a_x, axes[:, :, 1] = a_y, axes[:, :, 2] = n,
    all in camera coordinates (axes is a transposed view of `camera_frames`' frames).
    """
    c_cam, frames = camera_frames(centers, quats_wxyz, T_cam_from_world)
    return c_cam, frames.transpose(-1, -2)


def intrinsics_tuple(K: Tensor) -> tuple[float, float, float, float]:
    """(fx, fy, cx, cy) as Python floats."""
    k = K.detach().to("cpu", torch.float64)
    return float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2])
