"""Which x86 instruction set the CPU kernels are compiled for, chosen when the extension is built.

The per-pixel math has one source (`csrc/rasterize_math.h`); this only picks the code generation flags.
On a CPU with AVX2 + FMA (torch's own `get_cpu_capability()` says "AVX2" or "AVX512") the CPU sources are
compiled with `-mavx2 -mfma -mprefer-vector-width=128` (VEX three-operand code; docs/renderer.md says what
it is worth).  The flags are part of the extension's cache key (`loader.source_hash`), so
a cache folder shared by different machines holds one library per instruction set.  Results are
bit-identical to the baseline build: `-ffp-contract=off` stays, so no multiply-add is fused
(tests/render/test_render_isa.py).

`PLANA3R_EXT_ISA=baseline` forces the plain x86-64 (SSE2) build, `avx2` forces the AVX2 build (the library
then needs an AVX2 CPU to run), unset or `auto` chooses from the CPU.
"""

from __future__ import annotations

import os
import platform

# 128-bit vectors preferred: with 256-bit auto-vectorisation the forward got ~20 % slower on an AVX2-only
# EPYC (Zen 3), while the backward's gain (VEX three-operand scalar code, ~15 %) stays with 128-bit.
ISA_FLAGS = {"baseline": (), "avx2": ("-mavx2", "-mfma", "-mprefer-vector-width=128")}


def chosen_isa() -> str:
    """'avx2' or 'baseline' for this process (PLANA3R_EXT_ISA, else from the CPU)."""
    forced = os.environ.get("PLANA3R_EXT_ISA", "auto").strip().lower() or "auto"
    if forced != "auto":
        if forced not in ISA_FLAGS:
            raise ValueError(f"PLANA3R_EXT_ISA must be auto, {' or '.join(ISA_FLAGS)}; got {forced!r}")
        return forced
    if platform.machine().lower() not in ("x86_64", "amd64"):
        return "baseline"
    import torch

    return "avx2" if torch.backends.cpu.get_cpu_capability() in ("AVX2", "AVX512") else "baseline"


def isa_cflags() -> tuple[str, ...]:
    """Extra host compiler flags for the chosen instruction set."""
    return ISA_FLAGS[chosen_isa()]
