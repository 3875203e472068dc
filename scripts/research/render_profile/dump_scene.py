"""Dump the `plana3r bench render` room scene (camera-frame inputs + upstream gradients) for driver.cpp.

.venv/bin/python scripts/research/render_profile/dump_scene.py /tmp/scene1417.bin 1417
"""

import sys

import numpy as np
import torch
from plana3r_ext.common import camera_frames, intrinsics_tuple

from bench.room_layout import room_scene

out, P = sys.argv[1], int(sys.argv[2]) if len(sys.argv) > 2 else 1417
s = room_scene(P, height=384, width=512, seed=0)
c, frames = camera_frames(s.centers, s.quats, s.T_cam_from_world)
fx, fy, cx, cy = intrinsics_tuple(s.K)
gen = torch.Generator().manual_seed(1)
up = [torch.randn((3, s.height, s.width), generator=gen) for _ in range(2)]
with open(out, "wb") as f:
    np.array([P, s.height, s.width], np.int32).tofile(f)
    np.array([fx, fy, cx, cy], np.float64).tofile(f)
    for t in (c, frames, s.radii, up[0], up[1]):
        t.detach().float().contiguous().numpy().tofile(f)
