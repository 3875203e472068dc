"""Pieces shared by the torch reference and the compiled op: constants, output type, camera-frame setup.

The constants are duplicated as `constexpr`s in `csrc/rasterize_math.h`; `tests/render/test_constants.py`
checks that both sides agree.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import Tensor

from plana3r_core.geometry import quat_to_rotmat

NEAR_Z = 0.1  # a pixel's ray-plane hit nearer than this (metres, camera z) is not drawn
ALPHA_MIN = 1e-4  # contributions with alpha below this are skipped
TRANSMITTANCE_MIN = 1e-4  # compositing stops after the contributor that takes T below this
MAX_CONTRIBUTORS = 30  # at most this many contributors per pixel
TILE_SIZE = 16  # pixels per tile side in the compiled kernels (binning only; does not change the output)

# alpha = 2*sigmoid(-lambda*d) >= ALPHA_MIN  <=>  d <= EDGE_SUPPORT / lambda  (d: Chebyshev distance outside).
# So the support of a primitive is exactly the rectangle grown by EDGE_SUPPORT / lambda on every side.
EDGE_SUPPORT = math.log(2.0 / ALPHA_MIN - 1.0)  # = 9.9034...


class RasterOutput(NamedTuple):
    """What both implementations return (shapes for an H x W image, P primitives, C feature channels)."""

    depth: Tensor  # [H, W] sum of w * z (not divided by alpha)
    alpha: Tensor  # [H, W] 1 - final transmittance
    normal: Tensor  # [3, H, W] sum of w * n_cam (not renormalised)
    median_depth: Tensor  # [H, W] depth of the last contributor seen with T > 0.5 (0 if none)
    prim_id: Tensor  # [H, W] int64 index of the max-weight contributor, -1 where none
    features: Tensor | None  # [C, H, W] blended (soft) or picked (hard) features, None if not given


def to_camera_frame(centers: Tensor, quats_wxyz: Tensor, T_cam_from_world: Tensor) -> tuple[Tensor, Tensor]:
    """Centres and local axes in the camera frame (differentiable; done in torch for both backends).

    Returns (c_cam [P, 3], axes [P, 3, 3]) where axes[:, :, 0] = a_x, axes[:, :, 1] = a_y, axes[:, :, 2] = n,
    all in camera coordinates.
    """
    R_cw = T_cam_from_world[:3, :3]
    t_cw = T_cam_from_world[:3, 3]
    c_cam = centers @ R_cw.T + t_cw
    axes = R_cw @ quat_to_rotmat(quats_wxyz)
    return c_cam, axes


def intrinsics_tuple(K: Tensor) -> tuple[float, float, float, float]:
    """(fx, fy, cx, cy) as Python floats."""
    k = K.detach().to("cpu", torch.float64)
    return float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2])
