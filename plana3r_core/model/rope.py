"""2-D rotary position embedding (RoPE2D) as used by CroCo / DUSt3R with `pos_embed='RoPE100'`.

Each head vector is split into two halves: the first half is rotated by the token's row (y) position, the
second by its column (x) position, each with the standard 1-D RoPE (rotate-half convention, base frequency
`base`).  Positions are integer (y, x) pairs in row-major token order.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn


def patch_positions(h: int, w: int, batch: int, device: torch.device | str) -> Tensor:
    """Integer (y, x) token positions of an h x w grid, row-major.  -> [batch, h*w, 2] int64."""
    y = torch.arange(h, device=device)
    x = torch.arange(w, device=device)
    pos = torch.cartesian_prod(y, x)
    return pos[None].expand(batch, -1, -1)


def _rotate_half(x: Tensor) -> Tensor:
    x1, x2 = x.chunk(2, dim=-1)
    return torch.cat((-x2, x1), dim=-1)


class RoPE2D(nn.Module):
    """Applies RoPE2D to [B, heads, N, D] query/key tensors.  Holds no parameters or buffers."""

    def __init__(self, base: float = 100.0) -> None:
        super().__init__()
        self.base = float(base)

    def _cos_sin(
        self, dim: int, max_pos: int, device: torch.device, dtype: torch.dtype
    ) -> tuple[Tensor, Tensor]:
        inv_freq = 1.0 / (self.base ** (torch.arange(0, dim, 2, device=device, dtype=torch.float32) / dim))
        t = torch.arange(max_pos, device=device, dtype=torch.float32)
        freqs = torch.outer(t, inv_freq)
        freqs = torch.cat((freqs, freqs), dim=-1)  # [max_pos, dim]
        return freqs.cos().to(dtype), freqs.sin().to(dtype)

    def forward(self, tokens: Tensor, positions: Tensor) -> Tensor:
        """tokens: [B, heads, N, D] (D divisible by 4); positions: [B, N, 2] int (y, x) -> [B, heads, N,
        D]."""
        D = tokens.shape[-1]
        if D % 4:
            raise ValueError(f"RoPE2D needs a head width divisible by 4, got {D}")
        half = D // 2
        max_pos = int(positions.max()) + 1 if positions.numel() else 1
        cos, sin = self._cos_sin(half, max_pos, tokens.device, tokens.dtype)
        out = []
        for axis, part in enumerate(tokens.split(half, dim=-1)):
            pos = positions[..., axis]  # [B, N]
            c = cos[pos][:, None]  # [B, 1, N, half]
            s = sin[pos][:, None]
            out.append(part * c + _rotate_half(part) * s)
        return torch.cat(out, dim=-1)
