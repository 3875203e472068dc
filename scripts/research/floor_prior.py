"""Fit the camera-height prior of the floor cue on the real TRAINING split only (docs/twoview.md).

    python scripts/research/floor_prior.py --root ../shared/data/real [--pairs 40] [--threads 1]

1. Every training frame with depth (`plana3r_core.data.split.split_frames(root)["train"]`): the ground-truth
   floor of `evaluation.floor.gt_floor`; per source and pooled: frames with a floor, median camera height,
   10-90 % range, and the spread of log height (1.4826 x MAD) = the floor cue's sigma.
2. The network's scale on training pairs (`split.training_pairs`, two-view pairs with depth on both views, at
   most --pairs, seed 0): `pipeline.reconstruct` (pose auto, no refinement), median of rendered / GT depth
   of both views; the spread of its log = the network's sigma.
Prints both and the constants to paste into plana3r_core/twoview/floor.py (PRIOR).
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np


def say(*parts: object) -> None:
    sys.stdout.write(" ".join(str(p) for p in parts) + "\n")


def nmad(x: np.ndarray) -> float:
    return float(1.4826 * np.median(np.abs(x - np.median(x))))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--root", required=True)
    ap.add_argument("--pairs", type=int, default=40)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()

    import torch

    from plana3r_core.data.real import load_scene
    from plana3r_core.data.split import TRAIN, split_frames, training_pairs
    from plana3r_core.evaluation.floor import gt_floor

    torch.set_num_threads(args.threads)
    scenes: dict = {}
    heights: dict[str, list[float]] = {}
    counts: dict[str, list[int]] = {}
    for f in split_frames(args.root)[TRAIN]:
        if not f.has_depth:
            continue
        sc = scenes.setdefault(f.scene_dir, load_scene(f.scene_dir))
        _, depth, K = sc.read(f.key[2])
        g = gt_floor(depth, K)
        c = counts.setdefault(f.key[0], [0, 0])
        c[1] += 1
        if g is not None:
            c[0] += 1
            heights.setdefault(f.key[0], []).append(g.height_m)
    out: dict = {"sources": {}}
    say("| source | frames with depth | with a floor | median height (m) | 10-90 % (m) | sigma log |")
    say("|---|---|---|---|---|---|")
    for src, (found, total) in counts.items():
        h = np.asarray(heights.get(src, []))
        row = {"frames": total, "floor": found}
        if h.size:
            row |= {"median_m": float(np.median(h)), "p10_m": float(np.percentile(h, 10)),
                    "p90_m": float(np.percentile(h, 90)), "sigma_log": nmad(np.log(h))}  # fmt: skip
            say(f"| {src} | {total} | {found} | {row['median_m']:.3f} | "
                f"{row['p10_m']:.2f}–{row['p90_m']:.2f} | {row['sigma_log']:.3f} |")  # fmt: skip
        else:
            say(f"| {src} | {total} | 0 | — | — | — |")
        out["sources"][src] = row
    # pooled with equal weight per source (hololens' 90 frames of one room would otherwise be the prior)
    src_h = [np.asarray(v) for v in heights.values() if len(v)]
    pooled = np.concatenate([np.log(h) - 0 for h in src_h])
    w = np.concatenate([np.full(len(h), 1.0 / len(h)) for h in src_h])
    order = np.argsort(pooled)
    cw = np.cumsum(w[order]) / w.sum()
    med = float(np.exp(pooled[order][np.searchsorted(cw, 0.5)]))
    spread = float(np.sqrt(np.sum(w * (pooled - np.log(med)) ** 2) / w.sum()))
    out["pooled"] = {"median_m": med, "sigma_log_rms": spread}
    say(f"\npooled (equal weight per source): median {med:.3f} m, RMS log spread {spread:.3f}")

    from plana3r_core.evaluation.evaluate import _scale_ratio
    from plana3r_core.evaluation.pairs import real_eval_pair
    from plana3r_core.model import load_model
    from plana3r_core.options import ReconstructOptions
    from plana3r_core.pipeline import reconstruct

    refs = [r for r in training_pairs(args.root) if r.frame0 != r.frame1]
    refs = [r for r in refs if (sc := scenes.setdefault(r.scene_dir, load_scene(r.scene_dir)))
            and sc.frames[r.frame0].depth is not None and sc.frames[r.frame1].depth is not None]  # fmt: skip
    rng = np.random.default_rng(0)
    refs = [refs[i] for i in sorted(rng.choice(len(refs), min(args.pairs, len(refs)), replace=False))]
    model = load_model("tiny")
    opts = ReconstructOptions(model="tiny", refine=False)
    ratios = []
    for r in refs:
        p = real_eval_pair(scenes[r.scene_dir], r)
        with torch.inference_mode():
            recon = reconstruct(p.images, p.K, model, opts)
        ratios.append(_scale_ratio([recon.views[v].depth for v in range(2)], p.depth))
    lr = np.log(np.asarray(ratios))
    out["network"] = {"pairs": len(refs), "median_ratio": float(np.exp(np.median(lr))), "sigma_log": nmad(lr),
                      "rms_log": float(np.sqrt(np.mean(lr**2)))}  # fmt: skip
    say(
        f"network scale on {len(refs)} training pairs: median ratio {out['network']['median_ratio']:.3f}, "
        f"sigma log (NMAD) {out['network']['sigma_log']:.3f}, RMS log error {out['network']['rms_log']:.3f}"
    )
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=1)


if __name__ == "__main__":
    main()
