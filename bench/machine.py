"""What machine a benchmark ran on: CPU model, the instruction-set flags that decide kernel speed, core count.

Every `plana3r bench` subcommand prints `header_line()` first and writes `machine_info()` into its JSON under
"machine", so that numbers from different machines are never compared blindly (an AVX-512/AMX Xeon and an
AVX2-only EPYC give very different fp32/bf16 numbers for the same commit).
"""

from __future__ import annotations

import os
import platform
from pathlib import Path

# The flags that matter for the kernels here: SIMD width (the renderer, oneDNN/MKL, fbgemm int8) and the
# matrix units (bf16/int8 on AMX).  Any flag whose name starts with one of these is reported.
_FLAG_PREFIXES = ("avx2", "avx512", "amx", "fma", "f16c", "avx_vnni")


def _cpuinfo(text: str | None = None) -> tuple[str, list[str]]:
    """(model name, ISA flags of interest) from /proc/cpuinfo text (Linux), or ("", []) where absent."""
    if text is None:
        try:
            text = Path("/proc/cpuinfo").read_text()
        except OSError:
            return "", []
    model, flags = "", []
    for line in text.splitlines():
        key, _, value = line.partition(":")
        key = key.strip()
        if key == "model name" and not model:
            model = value.strip()
        elif key == "flags" and not flags:
            flags = value.split()
        if model and flags:
            break
    return model, sorted({f for f in flags if f.startswith(_FLAG_PREFIXES)})


def machine_info(cpuinfo_text: str | None = None) -> dict:
    """CPU model, ISA flags of interest, logical CPUs, torch's CPU capability, 1-min load average."""
    model, flags = _cpuinfo(cpuinfo_text)
    info = {
        "cpu_model": model or platform.processor() or platform.machine(),
        "isa_flags": flags,
        "logical_cpus": os.cpu_count(),
        "load_average_1min": round(os.getloadavg()[0], 2) if hasattr(os, "getloadavg") else None,
    }
    try:
        import torch

        info["torch_cpu_capability"] = torch.backends.cpu.get_cpu_capability()
    except Exception:  # torch missing or too old: the rest is still useful
        info["torch_cpu_capability"] = None
    return info


def header_line(info: dict | None = None) -> str:
    """One line for a bench's header: `CPU: <model> (<n> logical CPUs); ISA: avx2 fma ...; load 1.2`."""
    info = machine_info() if info is None else info
    flags = " ".join(info["isa_flags"]) or "none of avx2/avx512/amx"
    cap = info.get("torch_cpu_capability")
    load = info.get("load_average_1min")
    return (
        f"CPU: {info['cpu_model']} ({info['logical_cpus']} logical CPUs); ISA: {flags}"
        + (f"; torch kernels: {cap}" if cap else "")
        + (f"; load average {load:.2f}" if load is not None else "")
    )
