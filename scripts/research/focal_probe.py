"""Does a `tiny` checkpoint's metric scale follow the focal length? (docs/model.md, "Canonical focal length")

For held-out synthetic pairs (seeds from 2·10⁹, never trained on; default rooms, horizontal field of view
55–75°) it takes per pair the median of predicted / true depth over view 1's low-grid cells, and fits
log(ratio) = a + slope · log(fx). A network that sees no intrinsics and returns metric depth as it is can
only judge distance from apparent size, so its ratio falls as 1 / fx (slope −1); a canonical-camera network
(`canonical_focal`) should show slope 0. Prints, per checkpoint, the median ratio, the slope and the spread
(std of log ratio).

    .venv/bin/python scripts/research/focal_probe.py [--pairs 60] CHECKPOINT [CHECKPOINT ...]

A checkpoint is any file `load_checkpoint` reads; a weights file records whether it was trained with a
canonical focal length (its config), so old metric weights are probed as they run.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
import torch

from plana3r_core.data.synthetic import HELDOUT_SEED_BASE, generate_pair
from plana3r_core.model import load_checkpoint
from plana3r_core.train.objective import patch_targets


def scale_ratios(model: torch.nn.Module, pairs: int) -> tuple[np.ndarray, np.ndarray]:
    """(fx of view 1 [pairs], median pred/GT depth ratio of view 1's low-grid cells [pairs])."""
    focal, ratio = [], []
    ps = model.config.patch_size
    for i in range(pairs):
        pair = generate_pair(HELDOUT_SEED_BASE + i)
        batch = {k: v[None] for k, v in pair.items()}
        img = batch["rgb"] * 2 - 1
        K = batch["K"]
        with torch.no_grad():
            low = model(img[:, 0], img[:, 1], K[:, 0], K[:, 1], with_primitives=False)["views"][0]["low"]
        h, w = low["depth"].shape[1:]
        gt, _ = patch_targets(batch, h, w, ps, ps // 2)
        g, p = gt["low"][0], low["depth"][0]
        ok = g > 0
        focal.append(float(K[0, 0, 0, 0]))
        ratio.append(float((p[ok] / g[ok]).median()))
    return np.array(focal), np.array(ratio)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoints", nargs="+")
    ap.add_argument("--pairs", type=int, default=60)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    lines = [
        "| checkpoint | canonical focal | median ratio | slope d log ratio / d log fx | spread (std log) |",
        "|---|---|---|---|---|",
    ]
    for path in args.checkpoints:
        model = load_checkpoint(path, name="tiny").eval()
        f, r = scale_ratios(model, args.pairs)
        lr = np.log(r)
        slope = np.polyfit(np.log(f), lr, 1)[0]
        fc = model.config.canonical_focal
        ratio = np.exp(np.median(lr))
        lines.append(f"| {path} | {fc or '—'} | {ratio:.3f} | {slope:+.2f} | {lr.std():.3f} |")
    lines.append(f"\n{args.pairs} held-out pairs, fx {f.min():.0f}–{f.max():.0f} px at 256 px wide")
    sys.stdout.write("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
