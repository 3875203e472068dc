"""Before/after overlays of the floor merge (docs/planes.md, "The floor as one plane").

    python scripts/research/floor_overlays.py --data split:../shared/data/real --set hololens_dvmvs \
        --count 2 --out docs/img

Runs the product pipeline (defaults) on the set's pairs in order (or only `--pairs`) and keeps the first
`--count` pairs on which the photos gave a floor (the GT depth has one, `evaluation.floor.gt_floor`) and
the floor merge changed the number of instances on the GT floor; writes `floor_<n>.png`: view 1's
segmentation overlay without the floor merge (left) and with it (right), each 320 px wide; prints the numbers.
"""

from __future__ import annotations

import argparse
import io
import sys
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", required=True)
    ap.add_argument("--set", required=True)
    ap.add_argument("--count", type=int, default=2)
    ap.add_argument("--out", default="docs/img")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument(
        "--pairs", default=None, help="comma-separated pair names (as in the eval JSON): only these"
    )
    args = ap.parse_args()

    import torch
    from PIL import Image

    from plana3r_core.evaluation.evaluate import _floor_instances
    from plana3r_core.evaluation.floor import gt_floor
    from plana3r_core.evaluation.pairs import resolve
    from plana3r_core.export.images import overlay_png
    from plana3r_core.model import load_model
    from plana3r_core.options import ReconstructOptions
    from plana3r_core.pipeline import reconstruct
    from plana3r_core.planes.stage import build_planes

    torch.set_num_threads(args.threads)
    sets = [s for s in resolve(args.data, None, 40) if s.name == args.set]
    model = load_model("tiny")
    opts = ReconstructOptions(model="tiny")
    off = opts.model_copy(update={"merge": opts.merge.model_copy(update={"floor": False})})
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    kept = 0
    refs = sets[0].refs
    if args.pairs:
        wanted = set(args.pairs.split(","))
        refs = [
            r for r in refs if any(f"{r.scene_dir.name}:{r.frame0}-{r.frame1}".endswith(w) for w in wanted)
        ]
    for p in type(sets[0])(sets[0].name, sets[0].description, refs, None):
        gt = gt_floor(p.depth[0], p.K[0])
        if gt is None:
            continue
        with torch.inference_mode():
            recon = reconstruct(p.images, p.K, model, opts)
        if recon.floor is None or recon.floor.plane_id is None:
            continue
        after, _ = _floor_instances(recon.views[0].labels, gt)
        img_after = overlay_png(p.images[0], recon.views[0].labels)
        build_planes(recon, off)
        before, _ = _floor_instances(recon.views[0].labels, gt)
        if before == after:
            continue
        img_before = overlay_png(p.images[0], recon.views[0].labels)
        tiles = [Image.open(io.BytesIO(b)).convert("RGB") for b in (img_before, img_after)]
        w = 320
        tiles = [t.resize((w, round(t.height * w / t.width))) for t in tiles]
        sheet = Image.new("RGB", (2 * w + 8, tiles[0].height), "white")
        sheet.paste(tiles[0], (0, 0))
        sheet.paste(tiles[1], (w + 8, 0))
        kept += 1
        path = out / f"floor_{kept}.png"
        sheet.save(path, optimize=True)
        sys.stdout.write(f"{path}: {p.name}: floor instances {before} -> {after}, camera height "
                         f"{recon.floor.height_m:.2f} m (GT {gt.height_m:.2f} m)\n")  # fmt: skip
        if kept >= args.count:
            break


if __name__ == "__main__":
    main()
