"""The instruction set of the CPU build is chosen at load time (plana3r_ext.isa) and is part of the cache key;
the AVX2 build renders bit-identically to the baseline x86-64 build (-ffp-contract=off: nothing is fused)."""

from __future__ import annotations

import os
import platform
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from plana3r_ext import isa, loader

SCRIPT = r"""
import sys, torch
from bench.room_layout import room_scene
from plana3r_core.render import render_primitives
from plana3r_ext.loader import load
info = load()
s = room_scene(600, height=192, width=256, seed=3)
xs = [t.detach().requires_grad_() for t in (s.centers, s.quats, s.radii)]
o = render_primitives(*xs, s.K, s.T_cam_from_world, s.height, s.width)
g = torch.Generator().manual_seed(1)
maps = (o.depth, o.alpha, o.normal, o.median_depth)
loss = sum((m * torch.randn(m.shape, generator=g)).sum() for m in maps)
loss.backward()
torch.save({"maps": [o.depth, o.alpha, o.normal, o.median_depth, o.prim_id],
            "grads": [x.grad for x in xs], "dir": str(info.directory)}, sys.argv[1])
"""


def test_isa_choice_and_cache_key(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("PLANA3R_EXT_ISA", "baseline")
    assert isa.chosen_isa() == "baseline" and isa.isa_cflags() == ()
    base_hash = loader.source_hash(False)
    monkeypatch.setenv("PLANA3R_EXT_ISA", "avx2")
    assert isa.chosen_isa() == "avx2" and "-mavx2" in isa.isa_cflags()
    assert loader.source_hash(False) != base_hash  # one cache folder per instruction set
    monkeypatch.setenv("PLANA3R_EXT_ISA", "avx512")
    with pytest.raises(ValueError, match="PLANA3R_EXT_ISA must be auto, baseline or avx2"):
        isa.chosen_isa()
    monkeypatch.delenv("PLANA3R_EXT_ISA")
    expect = "avx2" if torch.backends.cpu.get_cpu_capability() in ("AVX2", "AVX512") else "baseline"
    if platform.machine().lower() not in ("x86_64", "amd64"):
        expect = "baseline"
    assert isa.chosen_isa() == expect


@pytest.mark.skipif(
    torch.backends.cpu.get_cpu_capability() not in ("AVX2", "AVX512"), reason="needs an AVX2 CPU"
)
def test_avx2_build_is_bit_identical_to_baseline(tmp_path: Path) -> None:
    results = {}
    for name in ("baseline", "avx2"):
        env = {**os.environ, "PLANA3R_EXT_ISA": name, "PLANA3R_EXT_CUDA": "0"}
        out = tmp_path / f"{name}.pt"
        subprocess.run([sys.executable, "-c", SCRIPT, str(out)], env=env, check=True, timeout=1200)
        results[name] = torch.load(out)
    assert results["baseline"]["dir"] != results["avx2"]["dir"]
    for a, b in zip(results["baseline"]["maps"] + results["baseline"]["grads"],
                    results["avx2"]["maps"] + results["avx2"]["grads"], strict=True):  # fmt: skip
        assert torch.equal(a, b)
