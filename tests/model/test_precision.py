"""`--precision fp32|bf16|int8`: one owner (plana3r_core.model.precision), applied by load_model."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from plana3r_core.model import build_model, load_model
from plana3r_core.model.precision import PRECISIONS, apply_precision


def _run(model, imgs, K):
    with torch.inference_mode():
        f, pos, grid = model.encode(imgs)
        d1, d2 = model.decode(f[:1], pos[:1], f[1:], pos[1:])
        out = model.predict(d1, d2, grid, None, K[:1], K[1:], with_primitives=False)
    return out["views"][0]["low"]["depth"], out["pose"]["T_1_from_2"]


def test_int8_quantizes_backbone_linears_only_and_stays_close() -> None:
    torch.manual_seed(0)
    ref = build_model("tiny").eval()
    torch.manual_seed(0)
    q = apply_precision(build_model("tiny").eval(), "int8")
    from torch.ao.nn.quantized.dynamic import Linear as DynamicLinear

    assert not any(type(m) is nn.Linear for m in q.encoder.modules())
    assert sum(isinstance(m, DynamicLinear) for m in q.encoder.modules()) >= 4 * 6  # 4+ per block
    heads = [m for m in q.plane_head.modules() if isinstance(m, (nn.Linear, DynamicLinear))]
    assert all(type(m) is nn.Linear for m in heads)  # the heads stay float32
    assert q.precision == "int8" and q.backbone_autocast is None
    gen = torch.Generator().manual_seed(1)
    imgs = torch.rand(2, 3, 192, 256, generator=gen) * 2 - 1
    K = torch.tensor([[200.0, 0, 128], [0, 200.0, 96], [0, 0, 1]]).expand(2, 3, 3)
    d_ref, T_ref = _run(ref, imgs, K)
    d_q, T_q = _run(q, imgs, K)
    assert not torch.equal(d_ref, d_q)  # really a different computation
    rel = ((d_q - d_ref).abs() / d_ref.abs()).median()
    assert rel < 0.05, rel  # random weights: int8 stays within a few per cent (measured ~1 %)
    assert (T_q - T_ref).abs().max() < 0.1


def test_load_model_precision_choices() -> None:
    assert PRECISIONS == ("fp32", "bf16", "int8")
    assert load_model("tiny", precision="fp32").precision == "fp32"
    m = load_model("tiny", precision="bf16")
    assert m.precision == "bf16" and m.backbone_autocast == torch.bfloat16
    with pytest.raises(ValueError, match="precision must be one of fp32, bf16, int8"):
        load_model("tiny", precision="fp16")


def test_int8_refuses_non_cpu_model() -> None:
    model = build_model("tiny").eval().to("meta")
    with pytest.raises(ValueError, match="CPU only"):
        apply_precision(model, "int8")
