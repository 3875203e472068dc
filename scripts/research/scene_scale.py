"""Does the network tell a near scene from a far one? (docs/model_tiny.md, "Scene scale")

For every pair of each --data set it runs the pipeline network-only (no matching, no refinement) and takes
view 1's median depth, predicted and true (GT-valid pixels, 0.1-10 m).  Across the pairs it fits
log(pred median) = slope * log(GT median) + c and prints, per set: the pairs, the GT median depth (10 / 50 /
90 % over pairs), the spread of log GT and log pred medians over pairs, their correlation, the slope (1 = the
predicted scale follows the scene, 0 = the same depth for every scene) and the median per-pair scale ratio.

`--bands` adds, per set, the pairs grouped by their GT median depth (near < 1.5 m, middle, far >= 3.5 m):
the median scale ratio, view 1's AbsRel, and its AbsRel after bringing the prediction to the GT's median
(per pair: the error of the shape alone).  `--sheet DIR` writes one contact sheet per set (`<set>.png`):
view 1's photos sorted by GT median depth, each labelled with its index, GT and predicted median depth.

    .venv/bin/python scripts/research/scene_scale.py --data split:../shared/data/real --data synthetic:100 \
        [--checkpoint WEIGHTS] [--max-pairs 80] [--photo-textures /work/runs/real-train.npz] \
        [--texture-scale 2] [--bands] [--sheet /tmp/sheets]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch

BANDS = ((0.0, 1.5, "near < 1.5 m"), (1.5, 3.5, "middle"), (3.5, np.inf, "far >= 3.5 m"))
THUMB = (160, 120)


class PairScale(NamedTuple):
    pred: float  # view 1's predicted median depth (m)
    gt: float  # its GT median depth (m)
    abs_rel: float  # view 1's AbsRel
    abs_rel_aligned: float  # the same after scaling the prediction by gt / pred (the shape's error)


def pair_scale(model, pair, options) -> PairScale | None:
    """View 1's median depths and AbsRel (metrics.depth), or None without GT depth."""
    from plana3r_core.metrics.depth import depth_metrics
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
    raw = depth_metrics(pred, gt, min_depth=0.1, max_depth=10.0)
    aligned = depth_metrics(pred, gt, min_depth=0.1, max_depth=10.0, median_scale=True)
    return PairScale(float(np.median(pred[ok])), float(np.median(gt[ok])), raw.abs_rel, aligned.abs_rel)


def fit_row(name: str, rows: list[PairScale]) -> str:
    p, g = np.log(np.array([(r.pred, r.gt) for r in rows])).T
    slope, _ = np.polyfit(g, p, 1)
    corr = float(np.corrcoef(p, g)[0, 1])
    q = np.exp(np.percentile(g, [10, 50, 90]))
    return (f"| {name} | {len(p)} | {q[0]:.2f} / {q[1]:.2f} / {q[2]:.2f} | {g.std():.2f} | {p.std():.2f} | "
            f"{corr:.2f} | {slope:.2f} | {np.exp(np.median(p - g)):.2f} |")  # fmt: skip


def band_rows(name: str, rows: list[PairScale]) -> list[str]:
    """One table row per GT-depth band that holds a pair."""
    out = []
    for lo, hi, label in BANDS:
        band = [r for r in rows if lo <= r.gt < hi]
        if band:
            ratio = np.median([r.pred / r.gt for r in band])
            raw, aligned = np.mean([(r.abs_rel, r.abs_rel_aligned) for r in band], axis=0)
            out.append(f"| {name} | {label} | {len(band)} | {ratio:.2f} | {raw:.3f} | {aligned:.3f} |")
    return out


def write_sheet(path: Path, photos: list, rows: list[PairScale], cols: int = 10) -> None:
    """View-1 photos sorted by GT median depth, labelled "index gt G p P" (metres)."""
    from PIL import Image, ImageDraw

    order = sorted(range(len(rows)), key=lambda i: rows[i].gt)
    w, h = THUMB
    sheet = Image.new("RGB", (w * cols, h * ((len(order) + cols - 1) // cols)))
    for k, i in enumerate(order):
        thumb = Image.fromarray(photos[i]).convert("RGB").resize(THUMB)
        label = f"{i} gt {rows[i].gt:.1f} p {rows[i].pred:.1f}"
        ImageDraw.Draw(thumb).text((3, 2), label, fill=(255, 40, 40))
        sheet.paste(thumb, ((k % cols) * w, (k // cols) * h))
    path.parent.mkdir(parents=True, exist_ok=True)
    sheet.save(path)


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
    ap.add_argument("--bands", action="store_true", help="also a table by GT depth band (see the module doc)")
    ap.add_argument(
        "--sheet", type=Path, default=None, metavar="DIR", help="write a contact sheet per set in DIR"
    )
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
    bands = []
    for spec in a.data:
        for ps in resolve(spec, synthetic=synthetic, max_pairs=a.max_pairs):
            rows, photos = [], []
            for pair in ps:
                if (r := pair_scale(model, pair, options)) is not None:
                    rows.append(r)
                    photos.append(pair.images[0])
            if len(rows) >= 3:
                out.write(fit_row(ps.name, rows) + "\n")
                out.flush()
                bands += band_rows(ps.name, rows)
            if a.sheet and rows:
                write_sheet(a.sheet / f"{ps.name}.png", photos, rows)
    if a.bands:
        out.write("\n| set | GT median depth | pairs | scale ratio | AbsRel | AbsRel, median-aligned |\n"
                  "|---|---|---:|---:|---:|---:|\n" + "".join(r + "\n" for r in bands))  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
