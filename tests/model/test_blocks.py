"""Pin the tensor layouts a published checkpoint depends on, against textbook re-computations in the test.

qkv: the fused projection's output rows are [q (heads in order) | k | v]; heads are contiguous head_dim
slices; RoPE2D on q and k only; scale head_dim^-0.5.  Decoder block: x += SA(LN1 x); x += CA(LN2 x, LN_y y);
x += MLP(LN3 x).  Encoder block: pre-norm with exact-erf GELU.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from plana3r_core.model.blocks import Block, DecoderBlock
from plana3r_core.model.rope import RoPE2D, patch_positions


def _rope(x: torch.Tensor, pos: torch.Tensor) -> torch.Tensor:
    return RoPE2D(100.0)(x, pos)


def _mha(q_in, k_in, v_in, Wq, bq, Wk, bk, Wv, bv, Wo, bo, heads, qpos, kpos):
    """Textbook multi-head attention, one head at a time (float64)."""
    B, Nq, C = q_in.shape
    d = C // heads
    q, k, v = q_in @ Wq.T + bq, k_in @ Wk.T + bk, v_in @ Wv.T + bv
    outs = []
    for h in range(heads):
        sl = slice(h * d, (h + 1) * d)
        qh = _rope(q[..., sl][:, None], qpos)[:, 0]
        kh = _rope(k[..., sl][:, None], kpos)[:, 0]
        att = torch.softmax(qh @ kh.transpose(1, 2) / math.sqrt(d), dim=-1)
        outs.append(att @ v[..., sl])
    return torch.cat(outs, dim=-1) @ Wo.T + bo


def _ln(x, m):
    return F.layer_norm(x, (x.shape[-1],), m.weight, m.bias, eps=1e-6)


def _mlp(x, m):
    h = F.linear(x, m.fc1.weight, m.fc1.bias)
    return F.linear(0.5 * h * (1 + torch.erf(h / math.sqrt(2))), m.fc2.weight, m.fc2.bias)  # exact-erf GELU


def _randomise(module: torch.nn.Module) -> None:
    with torch.no_grad():
        for p in module.parameters():
            p.copy_(torch.randn_like(p) * 0.2)


def test_encoder_block_layout() -> None:
    torch.manual_seed(0)
    C, heads = 32, 4
    blk = Block(C, heads, 4.0, 1e-6).double()
    _randomise(blk)
    pos = patch_positions(2, 3, 2, "cpu")
    x = torch.randn(2, 6, C, dtype=torch.float64)
    rope = RoPE2D(100.0).tables(pos, C // heads, torch.float64)
    W, b = blk.attn.qkv.weight, blk.attn.qkv.bias
    h = _ln(x, blk.norm1)
    ref = x + _mha(h, h, h, W[:C], b[:C], W[C : 2 * C], b[C : 2 * C], W[2 * C :], b[2 * C :],
                   blk.attn.proj.weight, blk.attn.proj.bias, heads, pos, pos)  # fmt: skip
    ref = ref + _mlp(_ln(ref, blk.norm2), blk.mlp)
    torch.testing.assert_close(blk(x, rope), ref, rtol=1e-6, atol=1e-6)


def test_decoder_block_layout() -> None:
    torch.manual_seed(1)
    C, heads = 32, 4
    blk = DecoderBlock(C, heads, 4.0, 1e-6).double()
    _randomise(blk)
    xpos, ypos = patch_positions(2, 3, 1, "cpu"), patch_positions(3, 2, 1, "cpu")
    x = torch.randn(1, 6, C, dtype=torch.float64)
    y = torch.randn(1, 6, C, dtype=torch.float64)
    rt = RoPE2D(100.0)
    got = blk(x, y, rt.tables(xpos, C // heads, torch.float64), rt.tables(ypos, C // heads, torch.float64))
    W, b = blk.attn.qkv.weight, blk.attn.qkv.bias
    h = _ln(x, blk.norm1)
    r = x + _mha(h, h, h, W[:C], b[:C], W[C : 2 * C], b[C : 2 * C], W[2 * C :], b[2 * C :],
                 blk.attn.proj.weight, blk.attn.proj.bias, heads, xpos, xpos)  # fmt: skip
    ca = blk.cross_attn
    yn = _ln(y, blk.norm_y)
    r = r + _mha(_ln(r, blk.norm2), yn, yn, ca.projq.weight, ca.projq.bias, ca.projk.weight, ca.projk.bias,
                 ca.projv.weight, ca.projv.bias, ca.proj.weight, ca.proj.bias, heads, xpos, ypos)  # fmt: skip
    r = r + _mlp(_ln(r, blk.norm3), blk.mlp)
    torch.testing.assert_close(got, r, rtol=1e-6, atol=1e-6)
