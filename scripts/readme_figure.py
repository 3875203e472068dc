"""The README's picture: a real pair, and what the service returns for it (view 1's plane segmentation and
depth map, as written by `plana3r reconstruct`), side by side.

    plana3r reconstruct tests/data/real/demon_tum_rgbd/pair_00001/rgb/*.jpg --out /tmp/readme \
        --intrinsics tests/data/real/demon_tum_rgbd/pair_00001/intrinsics.txt --outputs views,json
    python scripts/readme_figure.py /tmp/readme tests/data/real/demon_tum_rgbd/pair_00001/rgb/*.jpg \
        --out docs/img/readme_pair.png
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

PANEL_W = 320
# a perceptual ramp (near = dark blue ... far = yellow) for the depth panel
RAMP = np.array(
    [[48, 18, 59], [70, 107, 227], [27, 207, 212], [97, 252, 108], [210, 233, 53], [249, 186, 56]]
)


def depth_image(path: Path) -> tuple[Image.Image, float, float]:
    """depth.png (16-bit millimetres, 0 = none) coloured near -> far, with its range in metres."""
    d = np.asarray(Image.open(path)).astype(np.float64) / 1000.0
    valid = d > 0
    lo, hi = np.percentile(d[valid], [2, 98]) if valid.any() else (0.0, 1.0)
    t = np.clip((d - lo) / max(hi - lo, 1e-6), 0, 1) * (len(RAMP) - 1)
    i = np.minimum(t.astype(int), len(RAMP) - 2)
    rgb = RAMP[i] + (RAMP[i + 1] - RAMP[i]) * (t - i)[..., None]
    rgb[~valid] = 255
    return Image.fromarray(rgb.astype(np.uint8)), float(lo), float(hi)


def panel(path: Path | Image.Image, caption: str) -> Image.Image:
    im = path if isinstance(path, Image.Image) else Image.open(path).convert("RGB")
    im = im.resize((PANEL_W, round(im.height * PANEL_W / im.width)), Image.Resampling.LANCZOS)
    out = Image.new("RGB", (im.width, im.height + 22), "white")
    out.paste(im, (0, 22))
    ImageDraw.Draw(out).text((4, 5), caption, fill="black")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("result", type=Path, help="the --out folder of plana3r reconstruct")
    ap.add_argument("photos", type=Path, nargs=2)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    res = json.loads((args.result / "result.json").read_text())
    t = res["views"][1]["translation_m"]
    src = res["views"][1]["twoview"]["pose_source"] if res["views"][1].get("twoview") else "network"
    depth, lo, hi = depth_image(args.result / "views/0/depth.png")
    panels = [
        panel(args.photos[0], "photo 1"),
        panel(args.photos[1], f"photo 2: t = ({t[0]:+.2f}, {t[1]:+.2f}, {t[2]:+.2f}) m, from {src}"),
        panel(args.result / "views/0/segmentation.png", f"view 1: {len(res['planes'])} plane instances"),
        panel(depth, f"view 1: metric depth, {lo:.1f} m (blue) to {hi:.1f} m (yellow)"),
    ]
    sheet = Image.new(
        "RGB", (sum(p.width for p in panels) + 6 * (len(panels) - 1), panels[0].height), "white"
    )
    x = 0
    for p in panels:
        sheet.paste(p, (x, 0))
        x += p.width + 6
    args.out.parent.mkdir(parents=True, exist_ok=True)
    sheet.save(args.out, optimize=True)


if __name__ == "__main__":
    main()
