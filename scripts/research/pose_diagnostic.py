"""How much of the relative pose a `tiny` checkpoint has learnt, beyond its median errors.

For held-out synthetic pairs (seeds from 2·10⁹, never trained on) it prints, per component of the
quaternion (w, x, y, z; w >= 0) and of the translation (metres, camera-2 → camera-1), the spread of the
prediction and of the ground truth, their correlation, and the least-squares slope of prediction on ground
truth (1 = full-size predictions, 0 = a constant).  A model whose rotation median equals the identity's can
still have a clearly non-zero correlation: it predicts the right direction of the motion, shrunk towards the
mean motion (what a mean-squared-error head does while it is unsure).

    .venv/bin/python scripts/research/pose_diagnostic.py [--checkpoint FILE] [--pairs 48]
"""

from __future__ import annotations

import argparse
import sys

import torch

from plana3r_core.data.synthetic import HELDOUT_SEED_BASE, generate_pair
from plana3r_core.geometry import rotmat_to_quat
from plana3r_core.model import load_model


def collect(checkpoint: str | None, pairs: int) -> dict[str, torch.Tensor]:
    model = load_model("tiny", checkpoint=checkpoint).eval()
    rows: dict[str, list[torch.Tensor]] = {"q": [], "q_gt": [], "t": [], "t_gt": []}
    for i in range(pairs):
        p = generate_pair(HELDOUT_SEED_BASE + i)
        img = p["rgb"] * 2 - 1
        with torch.inference_mode():
            out = model(img[:1], img[1:], p["K"][:1], p["K"][1:], with_primitives=False)
        # both quaternions from their rotation matrices: the same hemisphere (w >= 0) for prediction and GT
        rows["q"].append(rotmat_to_quat(out["pose"]["T_1_from_2"][:, :3, :3])[0])
        rows["t"].append(out["pose"]["t"][0])
        rows["q_gt"].append(rotmat_to_quat(p["T_1_from_2"][None, :3, :3])[0])
        rows["t_gt"].append(p["T_1_from_2"][:3, 3])
    return {k: torch.stack(v).double() for k, v in rows.items()}


def table(pred: torch.Tensor, gt: torch.Tensor, names: str) -> list[str]:
    lines = ["| component | std pred | std GT | correlation | slope |", "|---|---:|---:|---:|---:|"]
    for k, name in enumerate(names):
        p, g = pred[:, k], gt[:, k]
        cov = ((p - p.mean()) * (g - g.mean())).mean()
        corr = cov / (p.std(unbiased=False) * g.std(unbiased=False)).clamp_min(1e-12)
        slope = cov / g.var(unbiased=False).clamp_min(1e-12)
        lines.append(f"| {name} | {p.std():.3f} | {g.std():.3f} | {corr:.2f} | {slope:.2f} |")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", default=None, help="weights (default: the shipped tiny weights)")
    ap.add_argument("--pairs", type=int, default=48)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    r = collect(args.checkpoint, args.pairs)
    lines = [f"{args.pairs} held-out synthetic pairs, checkpoint {args.checkpoint or 'tiny (shipped)'}", ""]
    lines += ["quaternion (unit, w >= 0):", *table(r["q"], r["q_gt"], "wxyz"), ""]
    lines += ["translation (m):", *table(r["t"], r["t_gt"], "xyz")]
    sys.stdout.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
