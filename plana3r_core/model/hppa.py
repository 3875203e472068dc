"""HPPA: hierarchical primitive selection between the low (stride 16) and high (stride 8) grids.

Published behaviour, reproduced exactly (it is part of what the weights were trained with): the gradient of
the low-resolution predicted camera-frame normal map is taken with `torch.gradient` (central differences
inside, one-sided at the borders, unit spacing), its per-channel magnitude sqrt(gx^2 + gy^2) is summed over x,
y, z, and cells where the sum exceeds `g_th` (default 0.5) are "boundary" cells. A boundary cell is replaced
by its four high-resolution children; every other cell keeps its low-resolution primitive. Per view that gives
between (H/16)(W/16) and (H/8)(W/8) primitives, ordered [selected low, selected high].
"""

from __future__ import annotations

import torch
from torch import Tensor

from plana3r_core.primitives import LEVEL_HIGH, LEVEL_LOW, Primitives


def normal_gradient_magnitude(normals: Tensor) -> Tensor:
    """Sum over channels of the per-channel gradient magnitude.  normals: [B, h, w, 3] -> [B, h, w]."""
    if normals.ndim != 4 or normals.shape[-1] != 3:
        raise ValueError(f"normals must have shape [B, h, w, 3], got {tuple(normals.shape)}")
    if min(normals.shape[1:3]) < 2:
        raise ValueError(f"the normal grid must be at least 2x2, got {tuple(normals.shape[1:3])}")
    gy, gx = torch.gradient(normals, dim=(1, 2))
    return torch.sqrt(gx.square() + gy.square()).sum(dim=-1)


def boundary_mask(normals_low: Tensor, g_th: float = 0.5) -> Tensor:
    """Low-grid cells to split: [B, h, w, 3] camera-frame normals -> [B, h, w] bool."""
    return normal_gradient_magnitude(normals_low) > g_th


def upsample_mask(mask: Tensor) -> Tensor:
    """2x nearest-neighbour upsampling of a [B, h, w] mask -> [B, 2h, 2w]."""
    return mask.repeat_interleave(2, dim=-2).repeat_interleave(2, dim=-1)


def _cells(h: int, w: int, device: torch.device) -> Tensor:
    rows = torch.arange(h, device=device)[:, None].expand(h, w)
    cols = torch.arange(w, device=device)[None, :].expand(h, w)
    return torch.stack([rows, cols], dim=-1)  # [h, w, 2]


def grid_primitives(
    centers: Tensor, quats: Tensor, radii: Tensor, level: int, view: int, frame: int = 0
) -> Primitives:
    """All primitives of one grid of one sample.  centers [h, w, 3], quats [h, w, 4] (unit), radii [h, w,
    2]."""
    h, w = centers.shape[:2]
    n = h * w
    device = centers.device
    return Primitives(
        centers=centers.reshape(n, 3),
        quats=quats.reshape(n, 4),
        radii=radii.reshape(n, 2),
        view=torch.full((n,), view, dtype=torch.long, device=device),
        cell=_cells(h, w, device).reshape(n, 2),
        level=torch.full((n,), level, dtype=torch.long, device=device),
        frame=frame,
    )


def select_primitives(
    low: dict[str, Tensor], high: dict[str, Tensor], mask: Tensor, view: int, frame: int = 0
) -> Primitives:
    """HPPA selection for one sample.

    low / high: per-level predictions of one sample with `center` [h, w, 3], `quat` [h, w, 4], `radii` [h,
    w, 2]
    (and [2h, 2w, ...] for high); mask: [h, w] bool boundary cells.  Returns [kept low, children of split
    cells].
    """
    lo = grid_primitives(low["center"], low["quat"], low["radii"], LEVEL_LOW, view, frame)
    hi = grid_primitives(high["center"], high["quat"], high["radii"], LEVEL_HIGH, view, frame)
    keep_low = ~mask.reshape(-1)
    keep_high = upsample_mask(mask[None])[0].reshape(-1)
    return Primitives.cat([lo.select(keep_low), hi.select(keep_high)])
