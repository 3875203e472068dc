"""How much could the plane refinement gain with a perfect dense depth target? (docs/twoview.md, section 5)

Runs the default pipeline (pose=auto) on the pairs of each set of an eval --data spec four ways: without
refinement, with it (STEPS), and with it plus an oracle at STEPS and at 40 steps.  The oracle adds dense
target points (every 8th uploaded pixel, weight 1) whose depth is the GT depth brought to the network's own
median scale of that view: it gives the shape, never the scale.  Prints view-1 AbsRel raw and after median
alignment to the GT, δ<1.25 and seconds per pair.  The oracle wraps `pipeline._refine_view`: a diagnostic,
not a product path.

    .venv/bin/python scripts/research/refine_oracle.py ../shared/data/real/demon_tum_rgbd [--max-pairs 30]
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
import torch


def main(argv: list[str] | None = None) -> int:
    from bench.machine import header_line
    from plana3r_core import pipeline
    from plana3r_core.evaluation.pairs import resolve
    from plana3r_core.metrics.depth import depth_metrics
    from plana3r_core.model import load_model
    from plana3r_core.options import ReconstructOptions
    from plana3r_core.twoview import refine

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data", help="an eval --data spec")
    ap.add_argument("--max-pairs", type=int, default=30)
    ap.add_argument("--checkpoint", default=None)
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    state = {"gt": None, "on": False}
    product_view = pipeline._refine_view

    def oracle_view(run, k, geo, first):
        view = product_view(run, k, geo, first)
        gt = state["gt"][k]
        if not state["on"] or gt is None:
            return view
        v, u = np.mgrid[4 : gt.shape[0] : 8, 4 : gt.shape[1] : 8]
        z = gt[v, u]
        ok = (z > 0.1) & (z < 10)
        px = np.c_[u[ok], v[ok], np.ones(ok.sum())] @ run.geos[k].affine.T
        pxt = torch.from_numpy(px[:, :2]).to(view.prims.centers)
        d = torch.from_numpy(pipeline._network_depth(run, view.prims, k, view.T_cam_from_1).depth).to(pxt)
        dd = refine._sample(d[None], pxt[None])[0, 0].numpy()
        s = np.median(dd[dd > 0] / z[ok][dd > 0])  # the network's own scale of this view
        tz = torch.from_numpy(z[ok] * s).to(pxt)
        if view.target_px is not None:
            pxt, tz = torch.cat([view.target_px, pxt]), torch.cat([view.target_z, tz])
        view.target_px, view.target_z, view.target_weight = pxt, tz, 1.0
        return view

    pipeline._refine_view = oracle_view
    model = load_model("tiny", checkpoint=a.checkpoint)
    steps = refine.STEPS
    rows = [
        ("no refinement", False, False, steps),
        (f"refine {steps} steps", True, False, steps),
        (f"refine {steps} steps + oracle", True, True, steps),
        ("refine 40 steps + oracle", True, True, 40),
    ]
    out = sys.stdout
    for ps in resolve(a.data, max_pairs=a.max_pairs):
        res: dict[str, list] = {r[0]: [] for r in rows}
        for pair in ps:
            if pair.depth[0] is None:
                continue
            state["gt"] = pair.depth
            for name, on, oracle, n in rows:
                state["on"], refine.STEPS = oracle, n
                t = time.perf_counter()
                options = ReconstructOptions(model=model.config.name, refine=on)
                with torch.inference_mode():
                    rec = pipeline.reconstruct(pair.images, pair.K, model, options)
                raw = depth_metrics(rec.views[0].depth, pair.depth[0])
                aligned = depth_metrics(rec.views[0].depth, pair.depth[0], median_scale=True)
                res[name].append((raw.abs_rel, aligned.abs_rel, raw.delta1, time.perf_counter() - t))
        refine.STEPS = steps
        out.write(f"# {header_line()} | 1 thread | {ps.name}, {len(res[rows[0][0]])} pairs\n")
        out.write("| run | view-1 AbsRel | median-aligned | δ<1.25 | s/pair |\n|---|---:|---:|---:|---:|\n")
        for name, x in res.items():
            x = np.array(x)
            out.write(f"| {name} | {np.nanmean(x[:, 0]):.3f} | {np.nanmean(x[:, 1]):.3f} | "
                      f"{np.nanmean(x[:, 2]):.3f} | {x[:, 3].mean():.2f} |\n")  # fmt: skip
        out.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
