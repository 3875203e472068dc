"""The `--frame camera|gravity` flag shared by `plana3r reconstruct` and `plana3r submit` (options.frame).

A value other than the two exits with status 2 and argparse's message naming the flag
(`argument --frame: invalid choice: 'up' (choose from camera, gravity)`).
"""

from __future__ import annotations

import argparse
from typing import get_args

from plana3r_core.options import Frame

FRAMES = get_args(Frame)  # the options' own list: camera, gravity


def add_frame_argument(parser: argparse.ArgumentParser, default: str | None = "camera") -> None:
    parser.add_argument(
        "--frame",
        choices=FRAMES,
        default=default,
        help="world frame of every export: 'camera' (camera 1's OpenCV frame"
        + (", default" if default == "camera" else "")
        + ") or 'gravity' (z up, the floor at z = 0 where it is known; docs/api.md 'The export frame')"
        + ("" if default else "; default: the server's (camera)"),
    )
