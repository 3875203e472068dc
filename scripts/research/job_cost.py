"""Peak RSS and wall time of one job (reconstruct + write_artifacts, tiny model, CPU) per job size.

    .venv/bin/python scripts/research/job_cost.py               # the table's rows, one fresh process each
    .venv/bin/python scripts/research/job_cost.py N W H BOUND   # one row: N views of W x H, bound (0: none)

Prints one JSON line per row (docs/reliability.md, "Job cost")."""

from __future__ import annotations

import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROWS = [(2, 4032, 3024, 2048), (4, 4032, 3024, 2048), (2, 4032, 3024, 1024), (16, 4032, 3024, 512)]


def one(n: int, w: int, h: int, bound: int) -> dict:
    import numpy as np

    from plana3r_core.export import write_artifacts
    from plana3r_core.model import load_model
    from plana3r_core.options import ReconstructOptions
    from plana3r_core.pipeline import reconstruct

    rng = np.random.default_rng(0)
    blocks = (rng.random((h // 64 + 1, w // 64 + 1, 3)) * 255).astype(np.uint8)
    img = np.kron(blocks, np.ones((64, 64, 1), np.uint8))[:h, :w].copy()
    K = np.array([[0.8 * w, 0, w / 2 - 0.5], [0, 0.8 * w, h / 2 - 0.5], [0, 0, 1.0]])
    model = load_model("tiny", None, "cpu")
    idle = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss // 1024
    t0 = time.time()
    recon = reconstruct([img] * n, [K] * n, model, ReconstructOptions(), max_output_side=bound or None)
    with tempfile.TemporaryDirectory() as d:
        write_artifacts(recon, Path(d), ReconstructOptions())
    return {
        "n": n,
        "upload": f"{w}x{h}",
        "bound": bound,
        "maps": f"{recon.views[0].width}x{recon.views[0].height}",
        "s": round(time.time() - t0, 1),
        "idle_mb": idle,
        "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss // 1024,
        "timings_ms": {k: round(v) for k, v in recon.timings_ms.items()},
    }


def main() -> None:
    if len(sys.argv) == 5:
        print(json.dumps(one(*map(int, sys.argv[1:]))))  # noqa: T201
        return
    for row in ROWS:
        p = subprocess.run([sys.executable, __file__, *map(str, row)], capture_output=True, text=True)
        print(p.stdout.strip() or p.stderr[-500:], flush=True)  # noqa: T201


if __name__ == "__main__":
    main()
