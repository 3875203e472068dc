"""Import hygiene and the constants shared by Python and C++."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import plana3r_ext.common as common

CSRC = Path(common.__file__).resolve().parent / "csrc"


def test_importing_does_not_load_the_native_module() -> None:
    code = (
        "import sys, plana3r_core, plana3r_core.render, plana3r_ext, plana3r_ext.ops, plana3r_ext.reference\n"
        "import torch\n"
        "maps = open('/proc/self/maps').read()\n"
        "assert 'plana3r_ext_' not in maps, 'native library mapped at import'\n"
        "assert 'plana3r_ext.loader' not in sys.modules, 'loader imported at import time'\n"
        "assert not hasattr(torch.ops.plana3r, 'rasterize_fwd'), 'op registered at import'\n"
        "print('clean')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "clean"


def test_constants_match_the_header() -> None:
    text = (CSRC / "rasterize_math.h").read_text()

    def const(name: str) -> float:
        m = re.search(rf"constexpr (?:double|int) {name} = ([0-9.e+-]+);", text)
        assert m, name
        return float(m.group(1))

    assert const("kNearZ") == common.NEAR_Z
    assert const("kAlphaMin") == common.ALPHA_MIN
    assert const("kTransmittanceMin") == common.TRANSMITTANCE_MIN
    assert const("kMaxContributors") == common.MAX_CONTRIBUTORS
    assert const("kTileSize") == common.TILE_SIZE
    assert abs(const("kEdgeSupport") - common.EDGE_SUPPORT) < 1e-12
