"""The GPU image has no pycolmap (scripts/gpu_check.sh, gpu_session.sh, train_tiny_gpu.sh): the two-view stage
imports it lazily, inside the functions that call COLMAP's estimators, so everything those scripts run (the
CLI, build-ext, the renderer bench, training) and even the pipeline and the two-view package import without
it. Run in a subprocess in which `import pycolmap` fails."""

from __future__ import annotations

import subprocess
import sys

MODULES = (
    "plana3r_cli.main",
    "plana3r_core.pipeline",
    "plana3r_core.twoview",
    "plana3r_core.twoview.pose",
    "plana3r_core.twoview.refine",
    "plana3r_core.train.command",
    "plana3r_core.train.trainer",
    "plana3r_core.evaluation.command",
    "bench.render",
    "bench.model",
)


def test_nothing_the_gpu_scripts_import_needs_pycolmap() -> None:
    code = (
        "import sys\n"
        "sys.modules['pycolmap'] = None  # any `import pycolmap` now raises ImportError\n"
        f"for m in {MODULES!r}:\n"
        "    __import__(m)\n"
        "from plana3r_core.twoview.pose import estimate_pose\n"
        "from plana3r_core.twoview.match import Matches\n"
        "import numpy as np\n"
        "r = estimate_pose(Matches.none(), np.eye(3), np.eye(3))  # too few matches: COLMAP is not called\n"
        "assert r.source == 'network', r\n"
        "print('ok')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0 and out.stdout.strip().endswith("ok"), out.stderr[-3000:]
