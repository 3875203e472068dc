"""Before/after overlays of the room stage (docs/planes.md, "Planes that are the room").

    python scripts/research/room_overlays.py --data split:/work/shared/data/real --set hololens_dvmvs \
        --pairs 00362-00365 --out docs/img --name room_1

Runs the product pipeline on each pair twice, `--before` and `--after` (JSON options, default: snapping off /
on), and writes `<name>.png`: view 1's segmentation overlay before (left) and after (right), each 320 px
wide, with the floor instance (kind floor) outlined in white on the right; prints the numbers: instances,
instances on the true floor (`evaluation.room`), the floor's normal error and height, the kinds.
"""

from __future__ import annotations

import argparse
import io
import json
import sys
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", required=True)
    ap.add_argument("--set", required=True)
    ap.add_argument("--pairs", required=True, help="comma-separated pair names (suffixes, as in the eval)")
    ap.add_argument("--before", default='{"snap": {"enabled": false}}')
    ap.add_argument("--after", default='{"snap": {"enabled": true}}')
    ap.add_argument("--out", default="docs/img")
    ap.add_argument("--name", default="room")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()

    import cv2
    import numpy as np
    import torch
    from PIL import Image

    from plana3r_core.evaluation.floor import gt_floor
    from plana3r_core.evaluation.pairs import resolve
    from plana3r_core.evaluation.room import floor_numbers
    from plana3r_core.export.images import overlay_png
    from plana3r_core.model import load_model
    from plana3r_core.options import ReconstructOptions
    from plana3r_core.pipeline import reconstruct

    torch.set_num_threads(args.threads)
    s = next(s for s in resolve(args.data, None, 200) if s.name == args.set)
    wanted = args.pairs.split(",")
    refs = [r for r in s.refs if any(f"{r.scene_dir.name}:{r.frame0}-{r.frame1}".endswith(w) for w in wanted)]
    model = load_model("tiny")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for n, p in enumerate(type(s)(s.name, s.description, refs, None), start=1):
        gt = gt_floor(p.depth[0], p.K[0])
        tiles = []
        for label, opts in (("before", args.before), ("after", args.after)):
            options = ReconstructOptions.model_validate({"model": "tiny", **json.loads(opts)})
            with torch.inference_mode():
                recon = reconstruct(p.images, p.K, model, options)
            labels = recon.views[0].labels
            img = np.array(Image.open(io.BytesIO(overlay_png(p.images[0], labels))).convert("RGB"))
            floor = next((q for q in recon.planes if q.kind == "floor"), None)
            if floor is not None and label == "after":
                m = (labels == floor.id).astype(np.uint8)
                contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
                cv2.drawContours(img, contours, -1, (255, 255, 255), 3)
            tiles.append(Image.fromarray(img))
            fl = floor_numbers(recon, gt)
            kinds = {k: sum(q.kind == k for q in recon.planes) for k in ("floor", "ceiling", "wall", "other")}
            g = recon.gravity
            sys.stdout.write(
                f"{p.name} {label}: {len(recon.planes)} instances, kinds {kinds}, on the true floor "
                f"{fl.get('instances')}, floor found {fl['found']} real {fl['real']}, floor normal error "
                f"{fl.get('normal_deg')}, camera height {fl.get('height_m')} (true {fl.get('gt_height_m')}), "
                f"gravity {None if g is None else (g.source, round(float(g.confidence), 2))} "
                f"{fl.get('gravity_deg')}\n"
            )
        w = 320
        tiles = [t.resize((w, round(t.height * w / t.width))) for t in tiles]
        sheet = Image.new("RGB", (2 * w + 8, tiles[0].height), "white")
        sheet.paste(tiles[0], (0, 0))
        sheet.paste(tiles[1], (w + 8, 0))
        path = out / f"{args.name}_{n}.png"
        sheet.save(path, optimize=True)
        sys.stdout.write(f"{path}\n")


if __name__ == "__main__":
    main()
