"""The Plana3R network: CroCo backbone + upsampler + plane / pose (/ FoV / point-map) heads.

Forward outputs (documented in docs/model.md, "Forward outputs"):

    out = model(img1, img2, K1, K2)               # images [B, 3, H, W] in [-1, 1], K [B, 3, 3] network pixels
    out["views"][v]["low"|"high"][key]            # per view v (0, 1), per grid level
    out["views"][v]["boundary"], ["K"], ["primitives"], ["fov"], ["pts3d"], ["conf"]
    out["pose"]["quat_raw"|"quat"|"t"|"T_1_from_2"]

All 3-D quantities are in the *pair frame* (camera 1, OpenCV axes, metres) except `*_cam` (the view's own
camera frame).
"""

from __future__ import annotations

from contextlib import nullcontext

import torch
from torch import Tensor, nn

from plana3r_core.geometry import fov_to_intrinsics, grid_rays, make_pose, quat_normalize, quat_to_rotmat
from plana3r_core.model.backbone import CroCoBackbone
from plana3r_core.model.configs import Plana3RConfig
from plana3r_core.model.heads import CameraHead, FovHead, PlaneHead, Points3dHead, UpsampleHead
from plana3r_core.model.hppa import boundary_mask, select_primitives


class Plana3R(nn.Module):
    """Two-view planar-primitive and relative-pose network (published v1 / v2 layout, any width)."""

    def __init__(self, config: Plana3RConfig) -> None:
        super().__init__()
        self.config = config
        # Inference option: run the encoder/decoders under torch.autocast with this dtype (torch.bfloat16 is
        # fast on CPUs with AMX); the heads and all geometry stay float32.  None = plain float32.
        self.backbone_autocast: torch.dtype | None = None
        self.precision = "fp32"  # set by plana3r_core.model.precision.apply_precision
        dec_dim = config.decoder.embed_dim
        self.encoder = CroCoBackbone(config)
        self.upsample_head = UpsampleHead(dec_dim)
        self.plane_head = PlaneHead(dec_dim, config.head_dim)
        self.camera_head = CameraHead(dec_dim, config.head_dim)
        if config.predicts_fov:
            self.camera_head_fov = FovHead(dec_dim, config.head_dim)
            self.points3d_head = Points3dHead(dec_dim, config.head_dim, config.patch_size, config.pts3d_clip)

    @property
    def name(self) -> str:
        return self.config.name

    # ----------------------------------------------------------------------------------------------- stages
    def encode(self, img: Tensor) -> tuple[Tensor, Tensor, tuple[int, int]]:
        """Siamese encoder: img [B, 3, H, W] in [-1, 1] -> tokens [B, S, C], positions [B, S, 2], (h, w)."""
        with self._autocast(img.device):
            f, pos, grid = self.encoder.encode(img)
        return f.float(), pos, grid

    def decode(self, f1: Tensor, pos1: Tensor, f2: Tensor, pos2: Tensor) -> tuple[Tensor, Tensor]:
        """Cross-attention decoders -> final tokens of view 1 and view 2, [B, S, C_dec] each."""
        with self._autocast(f1.device):
            d1, d2 = self.encoder.decode(f1, pos1, f2, pos2)
        return d1.float(), d2.float()

    def _autocast(self, device: torch.device):
        if self.backbone_autocast is None:
            return nullcontext()
        return torch.autocast(device.type, dtype=self.backbone_autocast)

    def predict(
        self,
        d1: Tensor,
        d2: Tensor,
        grid: tuple[int, int],
        grid2: tuple[int, int] | None = None,
        K1: Tensor | None = None,
        K2: Tensor | None = None,
        T_1_from_2: Tensor | None = None,
        *,
        clamp_depth: bool = True,
        g_th: float = 0.5,
        with_primitives: bool = True,
    ) -> dict:
        """All heads on the decoder tokens; see the module docstring and docs/model.md for the outputs.

        grid, grid2: token grids (h, w) of view 1 and view 2 (grid2 = None: the same as view 1's).

        K1, K2: [B, 3, 3] in network pixels; None (v2 only) uses the predicted FoV. T_1_from_2: [B, 4, 4] pose
        used to place view 2's centres (training passes the ground truth); None uses the predicted pose.
        """
        cfg = self.config
        q_raw, t = self.camera_head(torch.cat([d1, d2], dim=1))
        scale = self.focal_scale(K1, K2)
        if scale is not None:
            t = t * scale[:, None]
        q = quat_normalize(q_raw)
        T_pred = make_pose(quat_to_rotmat(q), t)
        pose = {"quat_raw": q_raw, "quat": q, "t": t, "T_1_from_2": T_pred}
        T_used = T_pred if T_1_from_2 is None else T_1_from_2.to(T_pred)
        eye = torch.eye(4, dtype=T_pred.dtype, device=T_pred.device).expand_as(T_pred)

        views = []
        per_view = ((d1, grid, K1, eye), (d2, grid2 or grid, K2, T_used))
        for v, (tokens, (h, w), K, c2w) in enumerate(per_view):
            if tokens.shape[1] != h * w:
                raise ValueError(f"view {v + 1}: {tokens.shape[1]} tokens do not fill a {h}x{w} grid")
            H, W = h * cfg.patch_size, w * cfg.patch_size
            out: dict = {}
            if cfg.predicts_fov:
                out["fov"] = self.camera_head_fov(tokens)
                out["pts3d"], out["conf"] = self.points3d_head(tokens, (h, w))
                if K is None:
                    K = fov_to_intrinsics(out["fov"], H, W)
            if K is None:
                raise ValueError(
                    f"model {cfg.name!r} does not predict its field of view: intrinsics are required"
                )
            K = K.to(tokens)
            out["K"] = K
            levels = {"low": (tokens, (h, w), cfg.patch_size)}
            high_tokens = self.upsample_head(tokens, (h, w))
            levels["high"] = (high_tokens, (2 * h, 2 * w), cfg.high_stride)
            for level, (tok, (gh, gw), stride) in levels.items():
                out[level] = self._plane_level(tok, gh, gw, stride, K, c2w, clamp_depth, scale)
            out["boundary"] = boundary_mask(out["low"]["normal_cam"], g_th)
            if with_primitives:
                out["primitives"] = [
                    select_primitives(
                        {k: x[b] for k, x in out["low"].items() if k in ("center", "quat", "radii")},
                        {k: x[b] for k, x in out["high"].items() if k in ("center", "quat", "radii")},
                        out["boundary"][b],
                        view=v,
                    )
                    for b in range(tokens.shape[0])
                ]
            views.append(out)
        return {"views": views, "pose": pose}

    def focal_scale(self, K1: Tensor | None, K2: Tensor | None) -> Tensor | None:
        """[B] factor from the heads' canonical camera to the pair's (config.canonical_focal), None when the
        heads are metric as they are.  K1, K2: [B, 3, 3] network pixels."""
        f_c = self.config.canonical_focal
        if f_c is None or K1 is None:
            return None
        K2 = K1 if K2 is None else K2
        f1 = (K1[:, 0, 0] + K1[:, 1, 1]) / 2
        f2 = (K2[:, 0, 0] + K2[:, 1, 1]) / 2
        return (f1 * f2).sqrt() / f_c

    def _plane_level(
        self,
        tokens: Tensor,
        h: int,
        w: int,
        stride: int,
        K: Tensor,
        c2w: Tensor,
        clamp_depth: bool,
        scale: Tensor | None = None,
    ) -> dict[str, Tensor]:
        cfg = self.config
        B = tokens.shape[0]
        depth_raw, radii_raw, quat_raw = self.plane_head(tokens)
        depth = depth_raw = depth_raw.reshape(B, h, w)
        radii = radii_raw.reshape(B, h, w, 2)
        if scale is not None:  # the canonical camera's scene, brought to this pair's focal length
            depth = depth * scale.to(depth)[:, None, None]
            radii = radii * scale.to(radii)[:, None, None, None]
        depth = depth.clamp(cfg.depth_min, cfg.depth_max) if clamp_depth else depth
        radii = radii.clamp_min(cfg.radius_min)
        quat_raw = quat_raw.reshape(B, h, w, 4)
        quat = quat_normalize(quat_raw)
        normal = quat_to_rotmat(quat)[
            ..., 2
        ]  # pair frame (view-2 orientations are predicted in view 1's frame)
        R, t = c2w[:, :3, :3], c2w[:, :3, 3]
        normal_cam = torch.einsum("bij,bhwi->bhwj", R, normal)  # R^T n: the view's own camera frame
        center_cam = depth[..., None] * grid_rays(K, h, w, stride)
        center = torch.einsum("bij,bhwj->bhwi", R, center_cam) + t[:, None, None]
        return {
            "depth_raw": depth_raw,
            "depth": depth,
            "radii": radii,
            "quat_raw": quat_raw,
            "quat": quat,
            "normal": normal,
            "normal_cam": normal_cam,
            "center_cam": center_cam,
            "center": center,
        }

    # ---------------------------------------------------------------------------------------------- forward
    def forward(
        self,
        img1: Tensor,
        img2: Tensor,
        K1: Tensor | None = None,
        K2: Tensor | None = None,
        T_1_from_2: Tensor | None = None,
        *,
        clamp_depth: bool = True,
        g_th: float = 0.5,
        with_primitives: bool = True,
    ) -> dict:
        """img1, img2: [B, 3, H, W] in [-1, 1] (H, W multiples of the patch size).  See `predict`."""
        if img1.shape[0] != img2.shape[0]:
            raise ValueError(f"batch sizes differ: {img1.shape[0]} vs {img2.shape[0]}")
        if img1.shape[-2:] != img2.shape[-2:]:
            raise ValueError(
                f"both views must have the same size, got {tuple(img1.shape)} and {tuple(img2.shape)}"
            )
        B = img1.shape[0]
        f, pos, grid = self.encode(torch.cat([img1, img2]))
        d1, d2 = self.decode(f[:B], pos[:B], f[B:], pos[B:])
        return self.predict(
            d1,
            d2,
            grid,
            None,
            K1,
            K2,
            T_1_from_2,
            clamp_depth=clamp_depth,
            g_th=g_th,
            with_primitives=with_primitives,
        )
