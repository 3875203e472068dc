"""The scale-hint flags shared by `plana3r reconstruct` and `plana3r submit` (options.scale, docs/api.md).

    --baseline METRES                       views 1 and 2's camera centres are METRES apart
    --known-distance X1,Y1,X2,Y2,METRES     two pixels of view 1 (uploaded pixels) METRES apart in 3D
    --poses FILE                            JSON: a list of one 4x4 camera-to-world matrix per view (metres),
                                            or {"poses": [...], "convention": "opencv" | "arkit"}

At most one of them; the result is the `scale` object of ReconstructOptions (checked there).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def add_scale_arguments(parser: argparse.ArgumentParser) -> None:
    g = parser.add_mutually_exclusive_group()
    g.add_argument(
        "--baseline",
        type=float,
        metavar="METRES",
        help="known distance between the camera centres of views 1 and 2 (sets the metric scale)",
    )
    g.add_argument(
        "--known-distance",
        metavar="X1,Y1,X2,Y2,METRES",
        help="two pixels of view 1 (as uploaded) and the metric distance between the points there",
    )
    g.add_argument("--poses", type=Path, metavar="FILE",
                   help='JSON file: one 4x4 camera-to-world matrix per view in metres, or {"poses": [...], '
                   '"convention": "opencv"|"arkit"} (device poses, e.g. ARKit)')  # fmt: skip


def scale_from_args(args: argparse.Namespace) -> dict | None:
    """The options.scale object of the flags (None: no hint).  ValueError with a message on bad input."""
    if getattr(args, "baseline", None) is not None:
        return {"baseline_m": args.baseline}
    if getattr(args, "known_distance", None):
        parts = [p.strip() for p in args.known_distance.split(",")]
        try:
            x1, y1, x2, y2, d = (float(p) for p in parts)
        except ValueError:
            raise ValueError(
                f"--known-distance: expected X1,Y1,X2,Y2,METRES, got {args.known_distance!r}"
            ) from None
        return {"known_distance": {"view": 0, "p": [x1, y1], "q": [x2, y2], "distance_m": d}}
    if getattr(args, "poses", None) is not None:
        path = Path(args.poses)
        try:
            data = json.loads(path.read_text())
        except OSError as exc:
            raise ValueError(f"--poses: cannot read {path}: {exc.strerror}") from None
        except json.JSONDecodeError as exc:
            raise ValueError(f"--poses: {path} is not valid JSON ({exc.msg})") from None
        if isinstance(data, dict):
            if "poses" not in data:
                raise ValueError(f'--poses: {path}: a JSON object needs a "poses" list')
            out = {"poses": data["poses"]}
            if "convention" in data:
                out["convention"] = data["convention"]
            return out
        return {"poses": data}
    return None
