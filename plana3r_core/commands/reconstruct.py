"""`plana3r reconstruct IMG [IMG...] [--intrinsics FILE] [--model NAME] [--checkpoint PATH] --out DIR`

Runs the whole pipeline on local images and writes the same artifacts as the service:
DIR/result.json, DIR/scene.glb, DIR/primitives.ply, DIR/views/{k}/{segmentation,labels,depth,normal}.png,
and with `--outputs ...,colmap,nerfstudio,pointcloud,usdz` the exports for other tools: DIR/colmap.zip,
DIR/nerfstudio.zip, DIR/pointcloud.ply, DIR/scene.usdz (docs/api.md, "Exports"); with `floorplan` the floor
plan DIR/layout.json, DIR/floorplan.svg, DIR/floorplan.dxf, and the wall lengths and floor area printed.
The printed lines number views from 1 (view 1 = the first image, the reference frame); file paths and
result.json count from 0 (view 1's files are in views/0/).

One image is run as the pair (image, image): it gives that view's planes and depth, and no pose.

--frame camera|gravity: the world frame of every export (options.frame; docs/api.md "The export frame").

--baseline METRES, --known-distance X1,Y1,X2,Y2,METRES, --poses FILE: a metric scale hint (options.scale,
docs/api.md "Known scale"; plana3r_core.commands.scale_args).

--intrinsics: a text file holding one 3x3 K (used for every view; whitespace-separated rows, as read by
numpy.loadtxt), or a JSON file holding one 3x3 matrix, a list with one 3x3 matrix per image, an object
with such a value under "K" or "intrinsics", or the API's form: one {"fx", "fy", "cx", "cy"} object (for
every view) or a list with one per image, also under "intrinsics".  K is in pixels of the upright images
(EXIF orientation applied, as the images are used).  Without --intrinsics each view's K comes from the
photo's EXIF focal length, else the model's field of view (FoV models) or the prior, a 26 mm-equivalent
phone camera (fx = 26 x the diagonal / 43.27, `plana3r_core.inputs.photo`); the output says which, per view.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path
from typing import get_args

import numpy as np

from plana3r_core.commands.frame_args import add_frame_argument
from plana3r_core.commands.scale_args import add_scale_arguments, scale_from_args
from plana3r_core.inputs.intrinsics import FIELDS, Intrinsics, IntrinsicsError
from plana3r_core.options import Output

log = logging.getLogger(__name__)

OUTPUTS = get_args(Output)  # the options' own list: glb, glb_textured, ply, views, json, colmap, ...


def _say(message: str, err: bool = False) -> None:
    """Command output (stdout), or an error line (stderr)."""
    (sys.stderr if err else sys.stdout).write(message + "\n")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "images",
        nargs="+",
        type=Path,
        help="1-16 images of one scene (JPEG/PNG/WebP/HEIC); one gives its planes and depth, no pose",
    )
    parser.add_argument(
        "--intrinsics",
        type=Path,
        help="3x3 K text file (all views) or JSON (one K per view); default: from EXIF, else a prior",
    )
    parser.add_argument("--model", default="tiny", help="registered model name (default tiny)")
    parser.add_argument("--checkpoint", type=Path, help="weights file (.safetensors or published .pth)")
    parser.add_argument("--out", type=Path, required=True, help="output folder (created)")
    parser.add_argument(
        "--outputs", default="glb,ply,views,json", help=f"comma-separated subset of {','.join(OUTPUTS)}"
    )
    parser.add_argument("--device", default="cpu", help="torch device (cpu, cuda, cuda:1, ...)")
    parser.add_argument(
        "--precision",
        choices=["fp32", "bf16", "int8"],
        default="fp32",
        help="network precision (default fp32; bf16 needs AMX to be fast, int8 is CPU only; "
        "deviations in docs/benchmarks.md)",
    )
    parser.add_argument(
        "--g-th", type=float, default=None, help="HPPA normal-gradient threshold (default 0.5)"
    )
    parser.add_argument(
        "--render-backend",
        choices=["compiled", "reference"],
        default=None,
        help="renderer of the per-view depth/normal maps: 'compiled' (default: the native extension, built "
        "on first use and cached) or 'reference' (its pure-PyTorch twin, far slower; for checks)",
    )
    parser.add_argument(
        "--pose",
        choices=["auto", "network", "matches"],
        default="auto",
        help="relative poses: image matches + the network's metric scale with fall-backs (auto, default), "
        "the matched pose whenever found (matches), or the network alone (network); see docs/twoview.md",
    )
    parser.add_argument(
        "--refine",
        default=False,
        action=argparse.BooleanOptionalAction,
        help="test-time plane refinement against both photos (default off; docs/api.md: its gain and cost)",
    )
    parser.add_argument(
        "--no-bundle",
        dest="bundle",
        action="store_false",
        help="3+ images: chain the pair poses, no bundle adjustment (docs/twoview.md, N views)",
    )
    parser.add_argument(
        "--floor-prior",
        action=argparse.BooleanOptionalAction,
        default=False,
        help="fuse the network's metric scale with the camera's height above the floor seen in the photos "
        "(off by default: docs/quality.md, 'Run 9, 2026-12-21: the floor')",
    )
    add_frame_argument(parser)
    add_scale_arguments(parser)


def read_intrinsics(path: Path, n_views: int) -> list[np.ndarray]:
    """One 3x3 K per view from a text or JSON file (see the module docstring)."""
    if not path.is_file():
        raise ValueError(f"intrinsics file not found: {path}")
    text = path.read_text()
    if path.suffix.lower() == ".json" or text.lstrip().startswith(("[", "{")):
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path}: not valid JSON ({exc})") from None
        if isinstance(data, dict) and not set(data) & set(FIELDS):
            key = next((k for k in ("K", "intrinsics") if k in data), None)
            if key is None:
                raise ValueError(f"{path}: JSON object needs a 'K' or 'intrinsics' entry, or fx, fy, cx, cy")
            data = data[key]
        if isinstance(data, dict) or (isinstance(data, list) and data and isinstance(data[0], dict)):
            data = _from_api_objects(path, data)  # the API's form: {fx, fy, cx, cy}, or a list of them
        try:
            arr = np.asarray(data, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"{path}: intrinsics must be a 3x3 matrix or a list of 3x3 matrices") from None
    else:
        try:
            arr = np.loadtxt(path, dtype=np.float64, ndmin=2)
        except ValueError as exc:
            raise ValueError(f"{path}: not a numeric 3x3 matrix ({exc})") from None
    if arr.shape == (3, 3):
        return [arr] * n_views
    if arr.ndim == 3 and arr.shape[1:] == (3, 3):
        if arr.shape[0] != n_views:
            raise ValueError(f"{path}: {arr.shape[0]} intrinsics for {n_views} images (need one per image)")
        return list(arr)
    raise ValueError(f"{path}: intrinsics must be 3x3 or N x 3 x 3, got shape {list(arr.shape)}")


def _from_api_objects(path: Path, data: dict | list) -> list:
    """{fx, fy, cx, cy} objects (the API's `intrinsics` field) as 3x3 matrices."""
    items = [data] if isinstance(data, dict) else data
    try:
        Ks = [Intrinsics.from_mapping(item, k).matrix().tolist() for k, item in enumerate(items)]
    except IntrinsicsError as exc:
        raise ValueError(f"{path}: {exc}") from None
    return Ks[0] if isinstance(data, dict) else Ks


def _say_layout(recon) -> None:
    """The floor plan's wall lengths and floor area (`--outputs ...,floorplan`)."""
    plan = recon.layout
    _say(f"floor plan ({plan.scale_source} scale, gravity from {plan.gravity_source}): "
         f"{len(plan.walls)} walls, floor {plan.floor_area_m2:.2f} m² "
         f"({plan.floor_seen_m2:.2f} m² seen)")  # fmt: skip
    for w in plan.walls:
        how = "end to end" if w.closed else "seen part"
        _say(f"  wall {w.id}: {w.length_m:.3f} m ({how}), height {w.height_m:.2f} m, planes {w.plane_ids}")
    if plan.warning:
        _say(f"layout warning: {plan.warning}")
    for s in recon.skipped_outputs:
        _say(f"skipped {s['output']}: {s['reason']}")


def run(args: argparse.Namespace) -> int:
    from pydantic import ValidationError

    from plana3r_core.export import write_artifacts
    from plana3r_core.inputs.photo import load_photo, photo_intrinsics
    from plana3r_core.model import load_model
    from plana3r_core.options import ReconstructOptions, describe_errors
    from plana3r_core.pipeline import reconstruct

    try:
        for p in args.images:
            if not p.is_file():
                raise ValueError(f"image not found: {p}")
        outputs = [o.strip() for o in args.outputs.split(",") if o.strip()]
        bad = sorted(set(outputs) - set(OUTPUTS))
        if bad:
            raise ValueError(f"unknown outputs {bad}; choose from {list(OUTPUTS)}")
        opts = {
            "model": args.model,
            "outputs": outputs,
            "pose": args.pose,
            "refine": args.refine,
            "bundle": args.bundle,
            "floor_prior": args.floor_prior,
            "frame": args.frame,
        }
        if args.g_th is not None:
            opts["g_th"] = args.g_th
        scale = scale_from_args(args)
        if scale is not None:
            opts["scale"] = scale
        try:
            options = ReconstructOptions(**opts)
        except ValidationError as exc:
            raise ValueError(describe_errors(exc)) from None
        photos = []
        for p in args.images:
            try:
                photos.append(load_photo(p))
            except OSError as exc:
                raise ValueError(f"cannot read image {p}: {exc}") from None
        given = read_intrinsics(args.intrinsics, len(photos)) if args.intrinsics else None
        model = load_model(
            args.model, checkpoint=args.checkpoint, device=args.device, precision=args.precision
        )
        images = [ph.pixels for ph in photos]
        Ks, sources = given, None
        if given is None:  # EXIF, else the network's field of view or the prior
            found = [photo_intrinsics(ph, None, model.config.predicts_fov) for ph in photos]
            Ks, sources = [K for K, _ in found], [s for _, s in found]

        def progress(stage: str, fraction: float) -> None:
            log.debug("%s %.0f%%", stage, 100 * fraction)

        recon = reconstruct(images, Ks, model, options, progress, render_backend=args.render_backend,
                            intrinsics_source=sources)  # fmt: skip
    except ValueError as exc:
        _say(f"plana3r reconstruct: {exc}", err=True)
        return 2
    if not recon.planes and recon.views[0].labels is None:
        _say("plana3r reconstruct: the plane stage did not run", err=True)
        return 1
    paths = write_artifacts(recon, args.out, options)
    _say(f"model {recon.model}: {len(recon.views)} views, {len(recon.primitives)} primitives, "
          f"{len(recon.planes)} planes")  # fmt: skip
    if len(recon.views) == 1:
        _say("  one image: planes and depth of view 1 only, no pose (run as the pair (image, image))")
    for v in recon.views:
        t = v.T_1_from_k[:3, 3]
        tv = v.extras.get("twoview")
        how = "" if tv is None else f", pose from {tv['pose_source']} ({tv['inliers']} inliers)"
        src = v.extras.get("intrinsics_source", "given")
        _say(f"  view {v.index + 1} (views/{v.index}/): {v.width}x{v.height}, fx {v.K[0, 0]:.1f} px ({src}), "
             f"t = ({t[0]:+.3f}, {t[1]:+.3f}, {t[2]:+.3f}) m{how}")  # fmt: skip
    sc = recon.scale
    if sc is not None and sc.source != "network":
        _say(f"scale from {sc.source}: {sc.hint:.3f} m given, the network said {sc.network_scale:.3f} m "
             f"(factor {sc.factor:.3f})")  # fmt: skip
    if sc is not None and sc.warning:
        _say(f"scale warning: {sc.warning}")
    if recon.layout is not None:
        _say_layout(recon)
    _say(f"wrote {len(paths)} files to {args.out}")
    stages = ", ".join(f"{k} {v:.0f}" for k, v in recon.timings_ms.items())
    _say(f"timings (ms): {stages}")
    return 0
