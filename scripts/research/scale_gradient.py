"""Which way does the training objective push `tiny`'s global metric scale, per kind of sample?

For the batches of a run (its `config.json`: the same data, seeds and loss weights), it multiplies the
predicted scene of a checkpoint by a global factor λ (depths, half-extents and translation, through the
model's focal factor) and prints, per loss term and separately for the synthetic and the real samples, the
mean d(weighted term) / d(log λ) at λ = 1. Positive: the term would fall if the scene shrank; negative: if
it grew. Real samples trained up to scale (`--real-scale-free`) should show about 0 in every depth term.

    .venv/bin/python scripts/research/scale_gradient.py RUN/config.json CHECKPOINT \
        [--start 100000] [--steps 60]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch

from plana3r_core.data.cameras import CameraConfig
from plana3r_core.data.scene import SceneConfig
from plana3r_core.data.synthetic import SyntheticConfig
from plana3r_core.model import load_checkpoint
from plana3r_core.train.losses import LossWeights
from plana3r_core.train.objective import RenderLossConfig, compute_objective
from plana3r_core.train.trainer import TrainConfig, synthetic_batch


def train_config(path: str) -> TrainConfig:
    d = json.loads(Path(path).read_text())
    data = d.pop("data")
    scene, camera = SceneConfig(**data.pop("scene")), CameraConfig(**data.pop("camera"))
    data = {k: tuple(v) if isinstance(v, list) else v for k, v in data.items()}
    d["betas"] = tuple(d["betas"])
    weights = LossWeights(**d.pop("weights"))
    return TrainConfig(data=SyntheticConfig(scene=scene, camera=camera, **data), weights=weights, **d)


def scale_gradients(cfg: TrainConfig, model: torch.nn.Module, steps: range) -> dict[str, dict[str, float]]:
    """{"synthetic" | "real": {term: mean d(weight · term) / d log λ}} over the batches of `steps`."""
    base_scale = model.focal_scale
    sums: dict[str, dict[str, float]] = {"synthetic": {}, "real": {}}
    counts = {"synthetic": 0, "real": 0}
    for step in steps:
        batch = synthetic_batch(step, cfg)
        for kind, sel in (("real", batch["seed"] < 0), ("synthetic", batch["seed"] >= 0)):
            if not bool(sel.any()):
                continue
            b = {k: v[sel] for k, v in batch.items()}
            log_lam = torch.zeros((), requires_grad=True)
            model.focal_scale = lambda K1, K2, log_lam=log_lam: base_scale(K1, K2) * torch.exp(log_lam)
            img = b["rgb"] * 2 - 1
            out = model(img[:, 0], img[:, 1], b["K"][:, 0], b["K"][:, 1], b["T_1_from_2"])
            scale_free = None if cfg.real_metric else b["seed"] < 0
            _, terms = compute_objective(out, b, cfg.weights, model.config.patch_size, RenderLossConfig(),
                                         scale_free=scale_free)  # fmt: skip
            for name, value in terms.items():
                weighted = value * getattr(cfg.weights, name, 1.0)
                (g,) = torch.autograd.grad(weighted, log_lam, retain_graph=True, allow_unused=True)
                sums[kind][name] = sums[kind].get(name, 0.0) + (0.0 if g is None else float(g))
            counts[kind] += 1
    model.focal_scale = base_scale
    return {k: {n: v / max(counts[k], 1) for n, v in t.items()} for k, t in sums.items()}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config")
    ap.add_argument("checkpoint")
    ap.add_argument("--start", type=int, default=100000, help="first step (past the run's end: new batches)")
    ap.add_argument("--steps", type=int, default=60)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    cfg = train_config(args.config)
    model = load_checkpoint(args.checkpoint, name=cfg.model).eval()
    if model.config.canonical_focal is None:
        raise SystemExit("the probe scales the scene through the canonical focal factor; this model has none")
    grads = scale_gradients(cfg, model, range(args.start, args.start + args.steps))
    names = sorted({n for t in grads.values() for n in t})
    lines = ["| samples | " + " | ".join(names) + " | total |", "|---" * (len(names) + 2) + "|"]
    for kind, t in grads.items():
        cells = " | ".join(f"{t.get(n, 0.0):+.2f}" for n in names)
        lines.append(f"| {kind} | {cells} | {sum(t.values()):+.2f} |")
    sys.stdout.write("\n".join(lines) + f"\n\n{args.steps} batches from step {args.start}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
