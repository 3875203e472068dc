"""2-D rotary position embedding (RoPE2D) as used by CroCo / DUSt3R with `pos_embed='RoPE100'`.

Each head vector is split into two halves: the first half is rotated by the token's row (y) position, the
second by its column (x) position, each with the standard 1-D RoPE (rotate-half convention, base frequency
`base`).  Positions are integer (y, x) pairs in row-major token order.

The cos / sin tables depend only on the positions and the head width, so a backbone computes them once per
token sequence (`RoPE2D.tables`) and every attention layer applies them (`apply_rope`).
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor, nn


def patch_positions(h: int, w: int, batch: int, device: torch.device | str) -> Tensor:
    """Integer (y, x) token positions of an h x w grid, row-major.  -> [batch, h*w, 2] int64."""
    y = torch.arange(h, device=device)
    x = torch.arange(w, device=device)
    pos = torch.cartesian_prod(y, x)
    return pos[None].expand(batch, -1, -1)


class RopeTables(NamedTuple):
    """cos / sin for every token and head channel: [B, 1, N, D] each (D = head width)."""

    cos: Tensor
    sin: Tensor


def _rotate_halves(x: Tensor) -> Tensor:
    """Rotate-half inside each of the two (y, x) halves: [a, b | c, d] -> [-b, a | -d, c] (quarters of D)."""
    q = x.unflatten(-1, (2, 2, x.shape[-1] // 4))
    return torch.stack((-q[..., 1, :], q[..., 0, :]), dim=-2).flatten(-3)


def apply_rope(tokens: Tensor, tables: RopeTables) -> Tensor:
    """tokens [B, heads, N, D] rotated by their positions' tables."""
    return tokens * tables.cos + _rotate_halves(tokens) * tables.sin


class RoPE2D(nn.Module):
    """RoPE2D table builder.  Holds no parameters or buffers (nothing in the state dict)."""

    def __init__(self, base: float = 100.0) -> None:
        super().__init__()
        self.base = float(base)

    def tables(self, positions: Tensor, head_dim: int, dtype: torch.dtype = torch.float32) -> RopeTables:
        """positions [B, N, 2] int (y, x) -> tables for head width `head_dim` (divisible by 4)."""
        if head_dim % 4:
            raise ValueError(f"RoPE2D needs a head width divisible by 4, got {head_dim}")
        half = head_dim // 2
        device = positions.device
        inv_freq = 1.0 / (self.base ** (torch.arange(0, half, 2, device=device, dtype=torch.float32) / half))
        angles = positions.to(torch.float32)[..., None] * inv_freq  # [B, N, 2, half/2]
        angles = torch.cat((angles, angles), dim=-1).flatten(-2)  # [B, N, D]: y half then x half
        return RopeTables(angles.cos().to(dtype)[:, None], angles.sin().to(dtype)[:, None])

    def forward(self, tokens: Tensor, positions: Tensor) -> Tensor:
        """Convenience: tokens [B, heads, N, D] rotated by positions [B, N, 2]."""
        return apply_rope(tokens, self.tables(positions, tokens.shape[-1], tokens.dtype))
