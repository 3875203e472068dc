"""The pose step of `plana3r bench model` (variant `pipeline`: the default pipeline on the bench's pair),
today's estimator (git `main`'s plana3r_core/twoview/pose.py, read from git into a temporary module) against
the product's (COLMAP's estimators), in one process, alternating, so that both see the same machine load.

    nice -n 10 python scripts/research/twoview_pose_bench.py --rounds 3 --repeats 3 --threads 2

Each round measures `bench.model._measure(..., "pipeline", repeats)` once with each estimator (the first run
of each is the bench's own warm-up); the table gives the median over rounds of the per-round medians of the
stage timings (`timings_ms`: match, pose, scale, refine).
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
sys.path.insert(0, str(Path(__file__).resolve().parent))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()

    import torch
    from twoview_pose_compare import _main_pose_module

    from bench.machine import header_line, machine_info
    from bench.model import _load_pair, _measure
    from plana3r_core.model import build_model
    from plana3r_core.twoview import stage

    torch.set_num_threads(args.threads)
    old = _main_pose_module("163140c")  # the last commit with the OpenCV + scipy pose.py
    estimators = {
        "today (OpenCV MAGSAC + scipy)": old.estimate_pose,
        "COLMAP (pycolmap)": stage.estimate_pose,
    }
    images, K, source = _load_pair(None)
    torch.manual_seed(0)
    model = build_model("tiny").eval()
    sys.stdout.write(header_line(machine_info()) + f"\npair: {source}; threads {args.threads}\n")
    per: dict[str, list[dict]] = {k: [] for k in estimators}
    product = stage.estimate_pose
    try:
        for _ in range(args.rounds):
            for name, fn in estimators.items():
                stage.estimate_pose = fn
                res = _measure(model, images, K, "pipeline", args.repeats, None, args.threads)
                per[name].append(res["stages_ms"] | {"total": res["total_ms"], "source": res["pose_source"]})
    finally:
        stage.estimate_pose = product
    keys = ("match", "pose", "scale", "refine", "total")
    lines = ["| estimator | " + " | ".join(f"{k} ms" for k in keys) + " | pose source |", "|---" * 7 + "|"]
    for name, rows in per.items():
        cells = [f"{statistics.median(r[k] for r in rows):.1f}" for k in keys]
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {rows[-1]['source']} |")
        lines.append("|  per round, pose ms | " + ", ".join(f"{r['pose']:.1f}" for r in rows) + " |||||||")
    sys.stdout.write("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
