"""Inference precision of the network: one owner for the choice `fp32 | bf16 | int8`.

    fp32   plain float32 (the reference: what a checkpoint's numbers mean)
    bf16   encoder + decoders under bfloat16 autocast; heads and geometry stay float32.  Fast where the CPU
           has AMX-BF16 (3-5x on plana3r-v1); on AVX2-only CPUs it is emulated and slower.
    int8   dynamic int8 quantization of every nn.Linear of the encoder + decoders (weights int8 per output
           channel, activations quantized per call; fbgemm/x86 kernels, which have AVX2 and AVX-512 VNNI
           paths); heads, attention softmax, norms, RoPE and geometry stay float32.  CPU only.

The deviations from fp32 (depth, normals, pose) are measured by `plana3r bench model --variants
eager,bf16,int8` and listed in docs/benchmarks.md ("Model precision").  The default stays fp32 on every
machine: the measured int8 / bf16 deviations are not negligible for a metric reconstruction.
"""

from __future__ import annotations

import warnings

import torch
from torch import nn

from plana3r_core.model.configs import PRECISIONS


def check_precision(precision: str) -> str:
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}; got {precision!r}")
    return precision


def _int8_engine() -> str:
    engines = torch.backends.quantized.supported_engines
    for name in ("x86", "fbgemm"):  # x86 = fbgemm (+ onednn where it is faster); both have AVX2 kernels
        if name in engines:
            return name
    raise ValueError(f"int8 precision needs torch's fbgemm/x86 quantized engine; this torch has {engines}")


def apply_precision(model: nn.Module, precision: str) -> nn.Module:
    """Set `model` (a Plana3R, on its final device, in eval mode) to run at `precision`; returns it.

    int8 replaces the backbone's nn.Linear modules in place (the model can no longer be moved to another
    device or trained); bf16 and fp32 only set the backbone autocast dtype.
    """
    check_precision(precision)
    model.backbone_autocast = torch.bfloat16 if precision == "bf16" else None
    model.precision = precision
    if precision != "int8":
        return model
    device = next(model.parameters()).device
    if device.type != "cpu":
        raise ValueError(f"int8 precision runs on the CPU only (fbgemm); the model is on {device}")
    torch.backends.quantized.engine = _int8_engine()
    with warnings.catch_warnings():
        # torch.ao.quantization's eager-mode API is marked deprecated (in favour of torchao, not installed
        # here); it is what this torch ships for dynamic int8 linears on the CPU.
        warnings.simplefilter("ignore", DeprecationWarning)
        warnings.simplefilter("ignore", UserWarning)
        from torch.ao.quantization import quantize_dynamic

        quantize_dynamic(model.encoder, {nn.Linear}, dtype=torch.qint8, inplace=True)
    return model
