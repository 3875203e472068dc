"""Does the network tell a near scene from a far one? (docs/model_tiny.md, "Scene scale")

For every pair of each --data set it runs the pipeline network-only (no matching, no refinement) and takes
view 1's median depth, predicted and true (GT-valid pixels, 0.1-10 m).  Across the pairs it fits
log(pred median) = slope * log(GT median) + c and prints, per set: the pairs, the GT median depth (10 / 50 /
90 % over pairs), the spread of log GT and log pred medians over pairs, their correlation, the slope (1 = the
predicted scale follows the scene, 0 = the same depth for every scene) and the median per-pair scale ratio.

    .venv/bin/python scripts/scene_scale.py --data split:../shared/data/real --data synthetic:100 \
        [--checkpoint WEIGHTS] [--max-pairs 80] [--photo-textures /work/runs/real-train.npz] \
        [--texture-scale 2]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys

import numpy as np
import torch


def pair_medians(model, pair, options) -> tuple[float, float] | None:
    """(pred, GT) median depth of view 1, or None without GT depth."""
    from plana3r_core.pipeline import reconstruct

    gt = pair.depth[0]
    if gt is None:
        return None
    with torch.inference_mode():
        rec = reconstruct(pair.images, pair.K, model, options)
    pred = rec.views[0].depth
    ok = (gt > 0.1) & (gt < 10) & (pred > 0)
    if ok.sum() < 100:
        return None
    return float(np.median(pred[ok])), float(np.median(gt[ok]))


def fit_row(name: str, medians: list[tuple[float, float]]) -> str:
    p, g = np.log(np.array(medians)).T
    slope, _ = np.polyfit(g, p, 1)
    corr = float(np.corrcoef(p, g)[0, 1])
    q = np.exp(np.percentile(g, [10, 50, 90]))
    return (f"| {name} | {len(p)} | {q[0]:.2f} / {q[1]:.2f} / {q[2]:.2f} | {g.std():.2f} | {p.std():.2f} | "
            f"{corr:.2f} | {slope:.2f} | {np.exp(np.median(p - g)):.2f} |")  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    from bench.machine import header_line
    from plana3r_core.data.synthetic import SyntheticConfig
    from plana3r_core.evaluation.pairs import resolve
    from plana3r_core.model import load_model
    from plana3r_core.options import ReconstructOptions

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", action="append", required=True, help="an eval --data spec (repeatable)")
    ap.add_argument("--checkpoint", default=None, help="weights file (default: the shipped tiny weights)")
    ap.add_argument("--max-pairs", type=int, default=80)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--photo-textures", default=None,
                    help="packed real split (.npz) whose photos texture the synthetic sets' rooms (a probe: "
                    "does the slope hold when the surfaces look real?)")  # fmt: skip
    ap.add_argument("--photo-metric", action="store_true", help="with --photo-textures: at their real width")
    ap.add_argument("--texture-scale", type=float, default=None, metavar="F",
                    help="draw the synthetic sets' procedural textures F times their size (a probe: does the "
                    "network read distance off the textures' apparent size?)")  # fmt: skip
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    model = load_model("tiny", checkpoint=a.checkpoint)
    options = ReconstructOptions(model=model.config.name, pose="network", refine=False)
    out = sys.stdout
    out.write(f"# {header_line()} | threads {a.threads} | {a.checkpoint or 'shipped tiny'}\n")
    out.write("| set | pairs | GT median depth 10/50/90 % (m) | std log GT | std log pred | corr | slope "
              "| scale ratio |\n|---|---:|---|---:|---:|---:|---:|---:|\n")  # fmt: skip
    synthetic = None
    if a.photo_textures:
        synthetic = dataclasses.replace(SyntheticConfig(), photo_textures=a.photo_textures,
                                        photo_metric=a.photo_metric)  # fmt: skip
    if a.texture_scale:
        base = synthetic or SyntheticConfig()
        synthetic = dataclasses.replace(base, texture_scale=a.texture_scale)
    for spec in a.data:
        for ps in resolve(spec, synthetic=synthetic, max_pairs=a.max_pairs):
            medians = [m for pair in ps if (m := pair_medians(model, pair, options)) is not None]
            if len(medians) >= 3:
                out.write(fit_row(ps.name, medians) + "\n")
                out.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
