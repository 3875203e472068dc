"""Compile-only checks of the CUDA backend (no GPU needed): nvcc builds the kernels for sm_80 and sm_90,
and the Torch glue compiles with PLANA3R_WITH_CUDA against the CUDA headers.

The CPU torch wheel ships the c10/ATen CUDA headers but not the generated `cuda_cmake_macros.h`; the glue
check supplies an empty stand-in in a temporary folder (it only carries build-configuration macros).
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

CSRC = Path(__file__).resolve().parents[2] / "ext" / "csrc"
NVCC = shutil.which("nvcc")
pytestmark = pytest.mark.skipif(NVCC is None, reason="nvcc (CUDA toolkit) is not installed")


def _cuda_include() -> Path:
    out = subprocess.run([NVCC, "--version"], capture_output=True, text=True, check=True)
    real = Path(subprocess.run(["readlink", "-f", NVCC], capture_output=True, text=True).stdout.strip())
    for cand in (real.parent.parent / "include", Path("/usr/local/cuda/include")):
        if (cand / "cuda_runtime_api.h").exists():
            return cand
    # nvcc may be a wrapper script: ask it where its headers are
    dry = subprocess.run([NVCC, "--dryrun", "-c", "-x", "cu", "/dev/null"], capture_output=True, text=True)
    for tok in (dry.stderr + out.stdout).split():
        if tok.startswith("-I") and (Path(tok[2:].strip('"')) / "cuda_runtime_api.h").exists():
            return Path(tok[2:].strip('"'))
    pytest.fail("cannot locate the CUDA headers next to nvcc")


@pytest.mark.parametrize("arch", ["sm_80", "sm_90"])
def test_nvcc_compiles_kernels(arch: str, tmp_path: Path) -> None:
    cmd = [NVCC, "-std=c++17", "-O3", "-c", f"-arch={arch}", "-DNDEBUG", "--expt-relaxed-constexpr",
           str(CSRC / "rasterize_cuda.cu"), "-o", str(tmp_path / "k.o")]  # fmt: skip
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "warning" not in out.stderr.lower(), out.stderr
    assert (tmp_path / "k.o").stat().st_size > 10_000


def test_torch_glue_compiles_with_cuda(tmp_path: Path) -> None:
    import torch.utils.cpp_extension as ce

    shim = tmp_path / "shim" / "c10" / "cuda" / "impl"
    shim.mkdir(parents=True)
    (shim / "cuda_cmake_macros.h").write_text("#pragma once\n")
    incs = [
        str(tmp_path / "shim"),
        *ce.include_paths(),
        str(_cuda_include()),
        sysconfig.get_paths()["include"],
    ]
    cmd = ["c++", "-std=c++20", "-fsyntax-only", "-DPLANA3R_WITH_CUDA", f"-I{CSRC}"]
    cmd += [f"-isystem{p}" for p in incs] + [str(CSRC / "ops.cpp")]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-4000:]
    assert sys.platform.startswith("linux")
