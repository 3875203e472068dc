"""`plana3r eval --data DIR --model NAME [--json FILE]`: depth, pose and segmentation metrics of a model and
of the baselines (identity + median depth; SIFT + essential matrix) computed in the same run.

    plana3r eval --data synthetic --data ../shared/data/real --model tiny --json eval.json

Pipeline modes: `--pose auto|network|matches` and `--refine/--no-refine` (one mode), or `--modes` for
several rows of one run, e.g. `--modes network,matches,auto,auto+refine` (docs/twoview.md, docs/quality.md).
`--floor-prior`: every row with the floor prior off and on, plus the floor table (floors found and real,
floor instances before / after the floor merge; docs/quality.md, "Run 9, 2026-12-21: the floor").
`--gravity`: the gravity table (the angle of the up from the lines, its variants, the floor in the matches,
the network and the camera held upright to view 1's true floor normal; plana3r_core.evaluation.gravity).
`--intrinsics true,prior,matches`: rows per mode with the true K, the prior instead of it, and the prior with
the focal length from the matches (focal-length error and pose error).

`--scale-hint none,baseline,known-distance,poses`: one row per metric scale hint taken from the ground truth
(evaluation/scale_hints.py; docs/quality.md "known scale"), with the view-1 median-aligned AbsRel beside the
raw one; `--json PATH` also gets PATH.partial every 10 pairs.  `--depth-shape hint|always|off`: the
depth-shape step from the matches (options.depth_shape; docs/quality.md "Run 10, 2026-12-22").  `--snap
off,on`: every row with snapping to the room's axes off and on, and the room table (view 1's planes against
true planes fitted to the depth, the floor; docs/runs/2026-12-25-room-planes.md).

--data may be given several times: `synthetic[:N]` (held-out synthetic pairs), a source folder with
pairs_index.json, the real-data root (its demon_tum_rgbd, hololens_dvmvs, tum_fr3_long_office sources), or one
scene folder (scene.json layout or ScanNet export).
"""

from __future__ import annotations

import argparse
import logging

log = logging.getLogger(__name__)


def configure(parser: argparse.ArgumentParser) -> None:
    a = parser.add_argument
    a("--data", action="append", required=True, help="synthetic[:N] or a data folder (repeatable)")
    a("--model", default="tiny", help="registered model name (default tiny)")
    a("--checkpoint", default=None, help="weights file (safetensors, .pth, or a training checkpoint-*.pt)")
    a("--json", default=None, help="write the full results (summaries + per-pair rows) to this file")
    a("--max-pairs", type=int, default=40, help="pairs per real source (demon_tum_rgbd: all 80 by default)")
    a("--seed", type=int, default=0, help="seed of the real-pair sampling")
    a("--device", default="cpu")
    a("--threads", type=int, default=None, help="torch CPU threads")
    a("--render-backend", default=None, choices=["compiled", "reference"], help="renderer (default compiled)")
    a("--no-baselines", action="store_true", help="skip the baselines")
    a("--pose", default="auto", choices=["auto", "network", "matches"], help="pose mode (docs/twoview.md)")
    a("--refine", default=False, action=argparse.BooleanOptionalAction,
      help="test-time plane refinement (default off, as the product's)")  # fmt: skip
    a(
        "--depth-shape",
        default="hint",
        help="options.depth_shape (the depth shape from the matches, docs/twoview.md): hint (default), "
        "always or off; several, comma-separated (e.g. off,always), give every row once per mode",
    )
    a(
        "--snap",
        default=None,
        help="rows with snapping to the room's axes off and on (options.snap.enabled), comma-separated: "
        "off,on; with the room table (view 1's planes against the true planes: RI, VOI, SC, plane recall; "
        "the floor)",
    )
    a(
        "--floor-prior",
        action="store_true",
        help="every row twice, floor prior off and on, plus the floor table (found / real floors, floor "
        "instances before and after the floor merge; docs/quality.md)",
    )
    a(
        "--gravity",
        action="store_true",
        help="the gravity table: angle to view 1's true floor normal of the lines' up and its variants, "
        "the floor in the matches, the network and the camera held upright (evaluation/gravity.py)",
    )
    a(
        "--intrinsics",
        default=None,
        help="rows per mode with the pairs' true K, the prior (a 26 mm-equivalent camera on the diagonal, "
        "centre) and the prior + the focal length from the matches: comma-separated true,prior,matches "
        "(docs/twoview.md); colmap and colmap+matches: COLMAP's 1.2 x the long side instead of the prior "
        "(the prior until Run 11, a measured alternative)",
    )
    a(
        "--modes",
        default=None,
        help="several pipeline modes as rows of one run, comma-separated POSE or POSE+refine "
        "(e.g. network,matches,auto,auto+refine); overrides --pose/--refine",
    )
    a(
        "--scale-hint",
        default=None,
        help="rows with a metric scale hint taken from the ground truth, comma-separated: none, baseline "
        "(true baseline), known-distance (two GT points >= 1 m apart, fixed seed), poses (true poses); "
        "with --pose/--refine (not --modes); see plana3r_core.evaluation.scale_hints",
    )


def parse_modes(args: argparse.Namespace) -> list[tuple[str, bool]] | None:
    """The (pose, refine) rows of --modes; None without --modes (one row, "model", from --pose/--refine)."""
    if not args.modes:
        return None
    modes = []
    for token in (t.strip() for t in args.modes.split(",") if t.strip()):
        pose, _, extra = token.partition("+")
        if pose not in ("auto", "network", "matches") or extra not in ("", "refine"):
            raise ValueError(f"--modes: {token!r} is not POSE or POSE+refine (POSE: auto, network, matches)")
        modes.append((pose, extra == "refine"))
    return modes


def parse_intrinsics(args: argparse.Namespace) -> list[str] | None:
    """The --intrinsics rows (evaluate.INTRINSICS); None without --intrinsics."""
    from plana3r_core.evaluation.evaluate import INTRINSICS

    if not args.intrinsics:
        return None
    kinds = [t.strip() for t in args.intrinsics.split(",") if t.strip()]
    for k in kinds:
        if k not in INTRINSICS:
            raise ValueError(f"--intrinsics: {k!r} is not one of {', '.join(INTRINSICS)}")
    return kinds


def run(args: argparse.Namespace) -> int:
    import json
    import sys
    from pathlib import Path

    import torch

    from plana3r_core.data.cameras import CameraConfig
    from plana3r_core.data.real import DataFormatError
    from plana3r_core.data.synthetic import SyntheticConfig
    from plana3r_core.evaluation.evaluate import (
        evaluate_set,
        format_floor_table,
        format_focal_table,
        format_hint_table,
        format_pose_table,
        format_room_table,
        format_table,
    )
    from plana3r_core.evaluation.gravity import format_gravity_table
    from plana3r_core.evaluation.pairs import resolve
    from plana3r_core.evaluation.scale_hints import parse_hints
    from plana3r_core.model import get_config, load_model
    from plana3r_core.options import ReconstructOptions

    if args.threads:
        torch.set_num_threads(args.threads)
    try:
        modes = parse_modes(args)
        intrinsics = parse_intrinsics(args)
        hints = parse_hints(args.scale_hint)
        if hints and modes:
            raise ValueError("--scale-hint and --modes: give one of them (the hints use --pose/--refine)")
        shapes = [t.strip() for t in args.depth_shape.split(",") if t.strip()]
        snaps = [t.strip() for t in args.snap.split(",") if t.strip()] if args.snap else None
        if snaps and any(m not in ("off", "on") for m in snaps):
            raise ValueError(f"--snap: {args.snap!r} is not a comma-separated list of off, on")
        options = ReconstructOptions(model=args.model, pose=args.pose, refine=args.refine,
                                     depth_shape=shapes[0])  # fmt: skip
        cfg = get_config(args.model)
        width = cfg.long_side
        height = (width * 3 // 4) // cfg.patch_size * cfg.patch_size
        synthetic = SyntheticConfig(camera=CameraConfig(width=width, height=height))
        sets = [s for spec in args.data for s in resolve(spec, synthetic, args.max_pairs, args.seed)]
        model = load_model(args.model, checkpoint=args.checkpoint, device=args.device)
    except (ValueError, FileNotFoundError, DataFormatError) as e:
        log.error("%s", e)
        return 2
    backend = None if args.render_backend == "compiled" else args.render_backend
    _warm_up(model, sets, backend)
    results = []
    for s in sets:
        log.info("evaluating %s on %s", args.model, s.description)
        r = evaluate_set(model, s, render_backend=backend, with_baselines=not args.no_baselines, modes=modes,
                         options=options, floor_rows=args.floor_prior, intrinsics=intrinsics,
                         scale_hints=hints, depth_shapes=shapes if len(shapes) > 1 else None, snaps=snaps,
                         gravity_rows=args.gravity, partial=_partial_writer(args.json))  # fmt: skip
        results.append(r)
        sys.stdout.write(format_table(r) + "\n\n" + format_pose_table(r) + "\n\n")
        for wanted, table in ((args.floor_prior, format_floor_table), (intrinsics, format_focal_table),
                              (hints, format_hint_table), (args.gravity, format_gravity_table),
                              (snaps, format_room_table)):  # fmt: skip
            if wanted:
                sys.stdout.write(table(r) + "\n\n")
        sys.stdout.flush()
    if args.json:
        doc = {"model": args.model, "checkpoint": args.checkpoint, "modes": modes, "intrinsics": intrinsics,
               "scale_hints": hints, "sets": results}  # fmt: skip
        Path(args.json).write_text(json.dumps(doc, indent=1, default=float) + "\n")
        log.info("wrote %s", args.json)
    return 0


def _partial_writer(path: str | None):
    """Write each set's summary so far to PATH.partial (None without --json)."""
    if not path:
        return None
    import json
    from pathlib import Path

    def write(summary: dict) -> None:
        Path(path + ".partial").write_text(json.dumps(summary, indent=1, default=float) + "\n")

    return write


def _warm_up(model, sets, backend) -> None:
    """One untimed reconstruction (builds / loads the renderer, first-call allocations), so that the first
    mode's time per pair is not charged for it."""
    import torch

    from plana3r_core.options import ReconstructOptions
    from plana3r_core.pipeline import reconstruct

    for s in sets:
        for p in s:
            with torch.inference_mode():
                reconstruct(p.images, p.K, model, ReconstructOptions(model=model.config.name),
                            render_backend=backend)  # fmt: skip
            return
