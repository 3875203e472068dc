"""Cache, once, the pipeline state of every evaluation pair just before the `_scale` step (network outputs,
the two-view stage's matches, pose and triangulated inliers, the floor step), so that `depth_shape_probe.py`
can try depth-shape corrections with every scale hint in seconds instead of running the network again.

    nice -n 10 python scripts/research/depth_shape_cache.py --out /tmp/i27d/cache --threads 1

The sets are those of `plana3r eval`: `split:../shared/data/real` (DeMoN 80, HoloLens frames >= 100 40,
TUM fr1 2) and `../shared/data/real/tum_fr3_long_office --max-pairs 30` (seed 0).  One pickle per pair:
{"run": pipeline._Run without the model and the network's tensors, "gt": depth / K / pose}.
"""

from __future__ import annotations

import argparse
import logging
import pickle
import time
from pathlib import Path

import torch

from plana3r_core import pipeline
from plana3r_core.evaluation.pairs import resolve
from plana3r_core.model import load_model
from plana3r_core.options import ReconstructOptions

log = logging.getLogger("depth_shape_cache")
SPECS = (("split:../shared/data/real", 40), ("../shared/data/real/tum_fr3_long_office", 30))
BEFORE_SCALE = (
    pipeline._focal, pipeline._preprocess, pipeline._encode, pipeline._decode, pipeline._heads,
    pipeline._twoview, pipeline._bundle, pipeline._floor_scale,
)  # fmt: skip


def cache_pair(model, p, out: Path) -> None:
    options = ReconstructOptions(model=model.config.name, refine=False)
    Ks, sources = pipeline._validate(p.images, p.K, model, None)
    images, uploaded = list(p.images), [im.shape[:2] for im in p.images]
    bounded = [pipeline.bound_view(im, K, pipeline.MAX_OUTPUT_SIDE) for im, K in zip(images, Ks, strict=True)]
    param = next(model.parameters())
    run = pipeline._Run([b[0] for b in bounded], [b[1] for b in bounded], sources, model, options,
                        pipeline._Stages(None, param.device), None, param.device, param.dtype,
                        uploaded_hw=uploaded)  # fmt: skip
    with torch.inference_mode():
        for step in BEFORE_SCALE:
            step(run)
    run.model = None
    run.feats, run.decoded = [], {}
    run.heads = [pipeline._PairHeads(h.T_net, h.prims) for h in run.heads]
    gt = {"name": p.name, "depth": p.depth, "K": p.K, "T_1_from_2": p.T_1_from_2}
    out.write_bytes(pickle.dumps({"run": run, "gt": gt}))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", required=True)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    torch.set_num_threads(args.threads)
    model = load_model("tiny")
    model.eval()
    for spec, n in SPECS:
        for s in resolve(spec, None, n, 0):
            d = Path(args.out) / s.name
            d.mkdir(parents=True, exist_ok=True)
            t0 = time.perf_counter()
            for i, p in enumerate(s):
                f = d / f"{i:03d}.pkl"
                if not f.exists():
                    cache_pair(model, p, f)
            log.info("%s: %d pairs (%.0f s)", s.name, len(s), time.perf_counter() - t0)


if __name__ == "__main__":
    main()
