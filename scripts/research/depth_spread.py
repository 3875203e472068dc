"""How structured is the product's depth on real pairs? (docs/model_tiny.md, "Looked at")

For every 5th `demon_tum_rgbd` pair it runs the default pipeline without the plane refinement and prints,
per pair, the median ratio pred / GT of view 1's depth, the spread ratio std(log pred) / std(log GT) over
the GT-valid pixels (1 = as much depth structure as the scene; < 1 flatter) and the plane labels of view 1,
then the medians over the pairs.

    .venv/bin/python scripts/research/depth_spread.py WEIGHTS [--data ../shared/data/real/demon_tum_rgbd]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from plana3r_core.inputs.photo import load_image
from plana3r_core.model import load_checkpoint
from plana3r_core.options import ReconstructOptions
from plana3r_core.pipeline import reconstruct


def pair_row(folder: Path, model: torch.nn.Module) -> tuple[float, float, int]:
    scene = json.loads((folder / "scene.json").read_text())
    frames = scene["frames"][:2]
    K = np.array(scene["K"], dtype=np.float64)
    images = [load_image(folder / f["rgb"]) for f in frames]
    depth_png = np.asarray(Image.open(folder / frames[0]["depth"]), dtype=np.float32)
    gt = depth_png / scene.get("depth_scale", 1000)
    rec = reconstruct(images, [K, K], model, ReconstructOptions(model="tiny", refine=False))
    view = rec.views[0]
    ok = (gt > 0) & (gt < 10) & (view.depth > 0)
    log_p, log_g = np.log(view.depth[ok]), np.log(gt[ok])
    labels = 0 if view.labels is None else int(len(np.unique(view.labels[view.labels > 0])))
    return float(np.exp(np.median(log_p - log_g))), float(log_p.std() / log_g.std()), labels


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("weights")
    ap.add_argument("--data", default="../shared/data/real/demon_tum_rgbd")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    model = load_checkpoint(args.weights, name="tiny").eval()
    pairs = sorted(p for p in Path(args.data).iterdir() if (p / "scene.json").is_file())[::5]
    rows = [(p.name, *pair_row(p, model)) for p in pairs]
    lines = ["| pair | scale ratio | spread ratio | plane labels |", "|---|---|---|---|"]
    lines += [f"| {n} | {s:.2f} | {r:.2f} | {k} |" for n, s, r, k in rows]
    med = np.median(np.array([r[1:] for r in rows]), axis=0)
    lines.append(f"| **median of {len(rows)}** | {med[0]:.2f} | {med[1]:.2f} | {med[2]:.1f} |")
    sys.stdout.write("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
