"""Run by tests/planes/test_exports_tools.py in its own venv with nerfstudio 1.1.5 (the pinned torch cannot
share one with it): nerfstudio's own dataparser reads an unzipped nerfstudio.zip with orientation, centring
and auto-scale off; prints its cameras as JSON, and the rays nerfstudio's `Cameras` shoots through given
pixels (argv[2]: a JSON file of [[camera, u, v], ...], our pixel coordinates)."""

import json
import sys
from pathlib import Path

import torch
from nerfstudio.data.dataparsers.nerfstudio_dataparser import NerfstudioDataParserConfig

folder, pixels = Path(sys.argv[1]), json.loads(Path(sys.argv[2]).read_text())
config = NerfstudioDataParserConfig(data=folder, orientation_method="none", center_method="none",
                                    auto_scale_poses=False, scale_factor=1.0, eval_mode="all",
                                    load_3D_points=False)  # fmt: skip
out = config.setup().get_dataparser_outputs(split="train")
cams = out.cameras
idx = torch.tensor([[int(c)] for c, _, _ in pixels])
coords = torch.tensor([[v + 0.5, u + 0.5] for _, u, v in pixels], dtype=torch.float32)  # (row, col) at our
rays = cams.generate_rays(camera_indices=idx, coords=coords)  # pixel's centre: nerfstudio's i + 0.5
print(json.dumps({
    "camera_to_worlds": cams.camera_to_worlds.tolist(),
    "fx": cams.fx.squeeze(-1).tolist(), "fy": cams.fy.squeeze(-1).tolist(),
    "cx": cams.cx.squeeze(-1).tolist(), "cy": cams.cy.squeeze(-1).tolist(),
    "dataparser_transform": out.dataparser_transform.tolist(),
    "dataparser_scale": float(out.dataparser_scale),
    "image_filenames": [str(Path(p).relative_to(folder)) for p in out.image_filenames],
    "origins": rays.origins.tolist(), "directions": rays.directions.tolist(),
}))  # fmt: skip
