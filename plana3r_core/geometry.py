"""Rigid-body and camera geometry (OpenCV camera frame, quaternions as [w, x, y, z]).

All functions take and return torch tensors and broadcast over leading dimensions.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from plana3r_ext.common import quat_to_rotmat as quat_to_rotmat  # the one owner of q -> R (re-exported)
from torch import Tensor


def quat_normalize(q: Tensor, eps: float = 1e-12) -> Tensor:
    """Unit quaternion q / max(|q|, eps).  q: [..., 4] (w, x, y, z)."""
    return q / q.norm(dim=-1, keepdim=True).clamp_min(eps)


def quat_canonical(q: Tensor) -> Tensor:
    """The same rotation with w >= 0 (JSON convention).  q: [..., 4] unit."""
    return torch.where(q[..., :1] < 0, -q, q)


def rotmat_to_quat(R: Tensor) -> Tensor:
    """Unit quaternion (w >= 0) of a rotation matrix, robust for all angles.  R: [..., 3, 3] -> [..., 4]."""
    m = R.reshape(*R.shape[:-2], 9)
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = m.unbind(-1)
    # Four candidate (unnormalised) quaternions; pick the best-conditioned one per element.
    cands = torch.stack(
        [
            torch.stack([1 + m00 + m11 + m22, m21 - m12, m02 - m20, m10 - m01], -1),
            torch.stack([m21 - m12, 1 + m00 - m11 - m22, m01 + m10, m02 + m20], -1),
            torch.stack([m02 - m20, m01 + m10, 1 - m00 + m11 - m22, m12 + m21], -1),
            torch.stack([m10 - m01, m02 + m20, m12 + m21, 1 - m00 - m11 + m22], -1),
        ],
        dim=-2,
    )
    diag = torch.stack([m00 + m11 + m22, m00, m11, m22], -1)
    best = diag.argmax(-1, keepdim=True)
    q = torch.gather(cands, -2, best[..., None].expand(*best.shape, 4)).squeeze(-2)
    return quat_canonical(quat_normalize(q))


def quat_mul(a: Tensor, b: Tensor) -> Tensor:
    """Hamilton product a ⊗ b (rotation b first, then a).  [..., 4] x [..., 4] -> [..., 4]."""
    w1, x1, y1, z1 = a.unbind(-1)
    w2, x2, y2, z2 = b.unbind(-1)
    return torch.stack(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ],
        dim=-1,
    )


def make_pose(R: Tensor, t: Tensor) -> Tensor:
    """4x4 rigid transform from R [..., 3, 3] and t [..., 3]."""
    T = torch.zeros(*R.shape[:-2], 4, 4, dtype=R.dtype, device=R.device)
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1
    return T


def invert_pose(T: Tensor) -> Tensor:
    """Inverse of a rigid 4x4 transform (exact, no general matrix inverse).  [..., 4, 4]."""
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    Rt = R.transpose(-1, -2)
    return make_pose(Rt, -(Rt @ t[..., None])[..., 0])


def chain_poses(pair_poses: Sequence[Tensor]) -> list[Tensor]:
    """Adjacent-pair poses [T_1_from_2, T_2_from_3, ...] ([4, 4] each) -> [I, T_1_from_2, T_1_from_3, ...]."""
    if not pair_poses:
        raise ValueError("chain_poses needs at least one pair pose")
    out = [torch.eye(4, dtype=pair_poses[0].dtype, device=pair_poses[0].device)]
    for T in pair_poses:
        out.append(out[-1] @ T)
    return out


def grid_rays(K: Tensor, h: int, w: int, stride: int) -> Tensor:
    """Unit-depth rays K^-1 (s*i, s*j, 1) of an h x w grid of stride s.

    Cell (row j, column i) looks through the full-resolution pixel (s*i, s*j), the cell's *top-left* pixel.
    This is the published Plana3R convention, baked into its weights (no +s/2 offset).
    K: [B, 3, 3] (network pixels) -> [B, h, w, 3] with z = 1.
    """
    ys = torch.arange(h, device=K.device, dtype=K.dtype) * stride
    xs = torch.arange(w, device=K.device, dtype=K.dtype) * stride
    pix = torch.stack(
        [
            xs[None, :].expand(h, w),
            ys[:, None].expand(h, w),
            torch.ones(h, w, dtype=K.dtype, device=K.device),
        ],
        dim=-1,
    )  # [h, w, 3]
    rays = torch.einsum("bij,hwj->bhwi", torch.linalg.inv(K), pix)
    return rays / rays[..., 2:3]


def fov_to_intrinsics(fov: Tensor, height: int, width: int) -> Tensor:
    """K from (fov_h, fov_w) radians [..., 2]: fy = (H/2)/tan(fov_h/2), fx = (W/2)/tan(fov_w/2), principal
    point at (W/2, H/2) (the published convention).  -> [..., 3, 3]."""
    fy = (height / 2) / torch.tan(fov[..., 0] / 2)
    fx = (width / 2) / torch.tan(fov[..., 1] / 2)
    K = torch.zeros(*fov.shape[:-1], 3, 3, dtype=fov.dtype, device=fov.device)
    K[..., 0, 0] = fx
    K[..., 1, 1] = fy
    K[..., 0, 2] = width / 2
    K[..., 1, 2] = height / 2
    K[..., 2, 2] = 1
    return K


def intrinsics_to_fov(K: Tensor, height: int, width: int) -> Tensor:
    """(fov_h, fov_w) radians [..., 2] of K [..., 3, 3] for an image of the given size (training targets)."""
    fov_h = 2 * torch.atan((height / 2) / K[..., 1, 1])
    fov_w = 2 * torch.atan((width / 2) / K[..., 0, 0])
    return torch.stack([fov_h, fov_w], dim=-1)
