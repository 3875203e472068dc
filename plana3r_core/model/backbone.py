"""The CroCo/DUSt3R two-view backbone (`AsymmetricCroCo3DStereo` layout): a siamese ViT encoder and two
cross-attention decoders.

Module names match the published state dict under the `encoder.` prefix: `patch_embed.proj`, `mask_token`,
`enc_blocks.*`, `enc_norm`, `decoder_embed`, `dec_blocks.*`, `dec_blocks2.*`, `dec_norm` and the DUSt3R
linear heads `downstream_head1/2.proj`, which Plana3R never runs but which a strict load requires.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from plana3r_core.model.blocks import Block, DecoderBlock
from plana3r_core.model.configs import Plana3RConfig
from plana3r_core.model.rope import RoPE2D, patch_positions


class PatchEmbed(nn.Module):
    """Non-overlapping patch projection; any H, W that are multiples of the patch size."""

    def __init__(self, patch_size: int, dim: int) -> None:
        super().__init__()
        self.patch_size = patch_size
        self.proj = nn.Conv2d(3, dim, kernel_size=patch_size, stride=patch_size)

    def forward(self, img: Tensor) -> tuple[Tensor, Tensor, tuple[int, int]]:
        """img: [B, 3, H, W] -> tokens [B, N, C], positions [B, N, 2] (y, x), grid (H/p, W/p)."""
        B, _, H, W = img.shape
        p = self.patch_size
        if H % p or W % p:
            raise ValueError(f"image size {H}x{W} is not a multiple of the patch size {p}")
        x = self.proj(img)
        h, w = x.shape[-2:]
        return x.flatten(2).transpose(1, 2), patch_positions(h, w, B, img.device), (h, w)


class LinearPts3d(nn.Module):
    """DUSt3R's linear point-map head (kept for checkpoint compatibility; unused by Plana3R)."""

    def __init__(self, dim: int, patch_size: int, channels: int = 4) -> None:
        super().__init__()
        self.proj = nn.Linear(dim, channels * patch_size**2)


class CroCoBackbone(nn.Module):
    """Siamese encoder + two synchronously updated cross-attention decoders."""

    def __init__(self, cfg: Plana3RConfig) -> None:
        super().__init__()
        enc, dec = cfg.encoder, cfg.decoder
        self.rope = RoPE2D(cfg.rope_base)
        self.enc_head_dim = enc.embed_dim // enc.num_heads
        self.dec_head_dim = dec.embed_dim // dec.num_heads
        self.patch_embed = PatchEmbed(cfg.patch_size, enc.embed_dim)
        self.mask_token = nn.Parameter(torch.zeros(1, 1, dec.embed_dim))
        self.enc_blocks = nn.ModuleList(
            Block(enc.embed_dim, enc.num_heads, cfg.mlp_ratio, cfg.norm_eps) for _ in range(enc.depth)
        )
        self.enc_norm = nn.LayerNorm(enc.embed_dim, eps=cfg.norm_eps)
        self.decoder_embed = nn.Linear(enc.embed_dim, dec.embed_dim)
        self.dec_blocks = nn.ModuleList(
            DecoderBlock(dec.embed_dim, dec.num_heads, cfg.mlp_ratio, cfg.norm_eps) for _ in range(dec.depth)
        )
        self.dec_blocks2 = nn.ModuleList(
            DecoderBlock(dec.embed_dim, dec.num_heads, cfg.mlp_ratio, cfg.norm_eps) for _ in range(dec.depth)
        )
        self.dec_norm = nn.LayerNorm(dec.embed_dim, eps=cfg.norm_eps)
        self.downstream_head1 = LinearPts3d(dec.embed_dim, cfg.patch_size)
        self.downstream_head2 = LinearPts3d(dec.embed_dim, cfg.patch_size)
        self._init_weights()

    def _init_weights(self) -> None:
        # CroCo's initialisation: xavier-uniform linears with zero bias, unit LayerNorms, the patch projection
        # initialised like a linear layer, a N(0, 0.02) mask token.
        torch.nn.init.normal_(self.mask_token, std=0.02)
        w = self.patch_embed.proj.weight
        torch.nn.init.xavier_uniform_(w.view(w.shape[0], -1))
        for m in self.modules():
            if isinstance(m, nn.Linear):
                torch.nn.init.xavier_uniform_(m.weight)
                if m.bias is not None:
                    nn.init.zeros_(m.bias)
            elif isinstance(m, nn.LayerNorm):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)

    def encode(self, img: Tensor) -> tuple[Tensor, Tensor, tuple[int, int]]:
        """img: [B, 3, H, W] in [-1, 1] -> tokens [B, N, C_enc], positions [B, N, 2], grid (h, w)."""
        x, pos, grid = self.patch_embed(img)
        rope = self.rope.tables(pos, self.enc_head_dim, x.dtype)
        for blk in self.enc_blocks:
            x = blk(x, rope)
        return self.enc_norm(x), pos, grid

    def decode(self, f1: Tensor, pos1: Tensor, f2: Tensor, pos2: Tensor) -> tuple[Tensor, Tensor]:
        """Encoder tokens of both views -> final decoder tokens [B, N, C_dec] of both views.

        At every layer both decoders read the previous layer's outputs (a synchronous update).
        """
        x1 = self.decoder_embed(f1)
        x2 = self.decoder_embed(f2)
        r1 = self.rope.tables(pos1, self.dec_head_dim, x1.dtype)
        r2 = self.rope.tables(pos2, self.dec_head_dim, x2.dtype)
        for blk1, blk2 in zip(self.dec_blocks, self.dec_blocks2, strict=True):
            x1, x2 = blk1(x1, x2, r1, r2), blk2(x2, x1, r2, r1)
        return self.dec_norm(x1), self.dec_norm(x2)
