"""How many refinement steps the two-view stage needs (issue 13: the stage must add <= 1.5 s per pair).

    .venv/bin/python scripts/research/refine_steps_sweep.py --data ../shared/data/real/demon_tum_rgbd \
        --steps 0,8,12,20

Runs the default pipeline (pose=auto) on every pair of each --data set once per refinement step count
(0 = no refinement) and prints view-1 AbsRel / δ<1.25, all-view AbsRel, the metric translation error median
and seconds per pair.  The step count is `plana3r_core.twoview.refine.STEPS`, set here for each row.
"""

from __future__ import annotations

import argparse
import logging
import sys

import torch


def main(argv: list[str] | None = None) -> int:
    from bench.machine import header_line
    from plana3r_core.evaluation.evaluate import evaluate_set
    from plana3r_core.evaluation.pairs import resolve
    from plana3r_core.model import load_model
    from plana3r_core.options import ReconstructOptions
    from plana3r_core.twoview import refine

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", action="append", required=True, help="an eval --data spec (repeatable)")
    p.add_argument("--steps", default="0,8,12,20", help="comma-separated refinement step counts")
    p.add_argument("--checkpoint", default="tiny")
    p.add_argument("--max-pairs", type=int, default=40)
    p.add_argument("--threads", type=int, default=1)
    a = p.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    torch.set_num_threads(a.threads)
    out = sys.stdout
    out.write(f"# {header_line()} | threads {a.threads}\n")
    model = load_model(a.checkpoint)
    opts = ReconstructOptions(model=model.config.name)
    out.write("| set | refine steps | view-1 AbsRel | view-1 δ<1.25 | AbsRel (both views) | transl. (m) "
              "| s/pair |\n|---|---:|---:|---:|---:|---:|---:|\n")  # fmt: skip
    for spec in a.data:
        for ps in resolve(spec, max_pairs=a.max_pairs):
            for n in (int(s) for s in a.steps.split(",")):
                refine.STEPS = max(n, 1)
                r = evaluate_set(model, ps, options=opts, with_baselines=False, modes=[("auto", n > 0)])
                (m,) = r["methods"].values()
                v1, d = m.get("depth_view1", {}), m.get("depth", {})
                out.write(f"| {ps.name} | {n} | {v1.get('abs_rel', float('nan')):.3f} | "
                          f"{v1.get('delta1', float('nan')):.3f} | {d.get('abs_rel', float('nan')):.3f} | "
                          f"{m['pose'].get('translation_median_m', float('nan')):.3f} | "
                          f"{m['seconds_per_pair']:.2f} |\n")  # fmt: skip
                out.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
