"""Plana3R heads on the decoder tokens (module names as in the published state dict).

* `UpsampleHead` (`upsample_head`): tokens on the H/16 grid -> tokens on the H/8 grid (one transposed conv).
* `PlaneHead` (`plane_head`): per token, centre depth (ReLU), half-extents (ReLU) and a raw quaternion;
shared by
  both views and both resolutions.
* `CameraHead` (`camera_head`): relative pose from both views' tokens (mean-pooled MLPs).
* `FovHead` (`camera_head_fov`, v2): per-view (fov_h, fov_w) in radians.
* `Points3dHead` (`points3d_head`, v2): a dense DUSt3R-style point map with confidence.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn


def _mlp(dim: int, hidden: int, out: int | None, final_relu: bool) -> nn.Sequential:
    """Linear(dim, hidden) -> ReLU -> Linear(hidden, out or hidden) [-> ReLU]."""
    layers: list[nn.Module] = [nn.Linear(dim, hidden), nn.ReLU(), nn.Linear(hidden, out or hidden)]
    if final_relu:
        layers.append(nn.ReLU())
    return nn.Sequential(*layers)


class UpsampleHead(nn.Module):
    """[B, h*w, C] row-major tokens -> [B, 2h*2w, C] (ConvTranspose2d k3 s2 p1 op1, no activation)."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.conv_trans1 = nn.ConvTranspose2d(dim, dim, kernel_size=3, stride=2, padding=1, output_padding=1)

    def forward(self, tokens: Tensor, grid: tuple[int, int]) -> Tensor:
        B, N, C = tokens.shape
        h, w = grid
        x = tokens.transpose(1, 2).reshape(B, C, h, w)
        return self.conv_trans1(x).flatten(2).transpose(1, 2)


class PlaneHead(nn.Module):
    """Per-token primitive parameters: (depth [.., 1] >= 0, radii [.., 2] >= 0, raw quaternion [.., 4]
    wxyz)."""

    def __init__(self, dim: int, hidden: int) -> None:
        super().__init__()
        self.mlp_center_depth = _mlp(dim, hidden, 1, final_relu=True)
        self.mlp_radii = _mlp(dim, hidden, 2, final_relu=True)
        self.mlp_rot = nn.Sequential(nn.Linear(dim, hidden), nn.Linear(hidden, 4))  # no activation in between
        for mlp in (self.mlp_center_depth, self.mlp_radii):
            nn.init.kaiming_normal_(mlp[0].weight, nonlinearity="relu")
            nn.init.zeros_(mlp[0].bias)
            nn.init.xavier_uniform_(mlp[2].weight)
            nn.init.constant_(mlp[2].bias, 0.1)
        for layer in self.mlp_rot:
            nn.init.xavier_uniform_(layer.weight)

    def forward(self, tokens: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        return self.mlp_center_depth(tokens), self.mlp_radii(tokens), self.mlp_rot(tokens)


class CameraHead(nn.Module):
    """Relative pose from the concatenated low-res tokens of both views [B, 2S, C] -> (q_raw [B,4], t
    [B,3])."""

    def __init__(self, dim: int, hidden: int) -> None:
        super().__init__()
        self.mlp_pose_rot = _mlp(dim, hidden, None, final_relu=True)
        self.mlp_pose_trans = _mlp(dim, hidden, None, final_relu=True)
        self.fc_rot = nn.Linear(hidden, 4)
        self.fc_trans = nn.Linear(hidden, 3)
        # Start from the identity rotation (training-time only; a checkpoint overwrites it).
        with torch.no_grad():
            self.fc_rot.bias.copy_(torch.tensor([1.0, 0.0, 0.0, 0.0]))

    def forward(self, tokens: Tensor) -> tuple[Tensor, Tensor]:
        q_raw = self.fc_rot(self.mlp_pose_rot(tokens).mean(dim=1))
        t = self.fc_trans(self.mlp_pose_trans(tokens).mean(dim=1))
        return q_raw, t


class FovHead(nn.Module):
    """Per-view field of view: tokens [B, S, C] -> (fov_h, fov_w) [B, 2] radians, no activation."""

    def __init__(self, dim: int, hidden: int) -> None:
        super().__init__()
        self.mlp_fov = _mlp(dim, hidden, None, final_relu=True)
        self.fc_fov = nn.Linear(hidden, 2)
        with torch.no_grad():  # ~57 degrees at initialisation (a checkpoint overwrites it)
            self.fc_fov.bias.fill_(1.0)

    def forward(self, tokens: Tensor) -> Tensor:
        return self.fc_fov(self.mlp_fov(tokens).mean(dim=1))


class Points3dHead(nn.Module):
    """Dense point map: tokens [B, h*w, C] -> pts3d [B, H, W, 3] (clipped) and conf [B, H, W] = 1 + exp(c)."""

    def __init__(self, dim: int, hidden: int, patch_size: int, clip: float) -> None:
        super().__init__()
        self.patch_size = patch_size
        self.clip = clip
        self.mlp_pts3d = nn.Sequential(
            nn.Linear(dim, hidden), nn.ReLU(), nn.Linear(hidden, 4 * patch_size**2)
        )

    def forward(self, tokens: Tensor, grid: tuple[int, int]) -> tuple[Tensor, Tensor]:
        B = tokens.shape[0]
        h, w = grid
        x = self.mlp_pts3d(tokens).transpose(1, 2).reshape(B, -1, h, w)
        x = F.pixel_shuffle(x, self.patch_size).permute(0, 2, 3, 1)  # [B, H, W, 4]
        return x[..., :3].clamp(-self.clip, self.clip), 1 + x[..., 3].exp()
