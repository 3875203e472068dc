"""Step 4 of the two-view stage: test-time plane refinement (planar splatting against both photos).

The primitives of both views of a pair are optimised for `STEPS` Adam steps with the renderer's forward and
backward (the compiled op by default).  Each view renders its own primitives into its own camera at the
network's working resolution; the parameters are bounded offsets from the network's primitives:

* centre along the viewing ray of its camera: c = o + (c0 - o) exp(MAX_LOG_DEPTH tanh(s));
* orientation: q = normalise([1, (MAX_ROTATION tanh(w)) / 2]) ⊗ q0 (a bounded small rotation);
* half-extents: r = r0 exp(MAX_LOG_RADIUS tanh(p)).

Loss per view i (the other view j), summed over both views:

* photometric: view i's pixels are back-projected through its rendered depth, moved into camera j with the
  pair's pose and sampled from photo j; 0.85 (1 - SSIM) / 2 + 0.15 L1 (3x3 SSIM), on pixels the view covers
  (alpha > MIN_ALPHA), that land inside photo j, and where the warp explains the pixel better than no
  motion does (monodepth2's auto-mask);
* points (weight W_POINTS x the scale confidence): relative distance |D_i(p) / z - 1| of the rendered depth
  to the metric triangulated inliers of the pair, at their pixels;
* normal prior (weight W_NORMAL): 1 - cos of the angle between each primitive's normal and the network's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import torch
import torch.nn.functional as F
from torch import Tensor

from plana3r_core.geometry import invert_pose, quat_mul, quat_normalize, quat_to_rotmat
from plana3r_core.primitives import Primitives

STEPS = 12  # Adam steps (docs/twoview.md: 12 keep ~85 % of the AbsRel gain of 20 at 60 % of the cost)
LONG_SIDE = 128  # working long side (pixels): the network-resolution photos are average-pooled down to it
LR = 0.05  # Adam learning rate on the raw (unbounded) parameters
MAX_LOG_DEPTH = 0.4  # centre distance along its ray changes by at most a factor exp(±0.4) (0.67 .. 1.49)
MAX_ROTATION = 0.35  # radians per axis component of the orientation change (~20°)
MAX_LOG_RADIUS = math.log(1.5)  # half-extents change by at most a factor 1.5
MIN_ALPHA = 0.5  # pixels with less rendered coverage take no photometric or point loss
SSIM_WEIGHT = 0.85  # monodepth2's weighting of (1 - SSIM) / 2 against L1
W_POINTS = 1.0
W_NORMAL = 1.0


@dataclass
class RefineView:
    """One view of a pair as the refinement sees it (network resolution)."""

    image: Tensor  # [3, h, w] RGB in [0, 1]
    K: Tensor  # [3, 3] network pixels
    T_cam_from_1: Tensor  # [4, 4] camera-1 (scene) frame -> this camera
    prims: Primitives  # this view's primitives, scene frame
    target_px: Tensor | None = None  # [M, 2] pixels (network) of metric triangulated points
    target_z: Tensor | None = None  # [M] their depth in this camera (metres)
    target_weight: float = 0.0


class _Params(torch.nn.Module):
    def __init__(self, view: RefineView) -> None:
        super().__init__()
        p = view.prims
        self.c0, self.q0, self.r0 = p.centers.detach(), p.quats.detach(), p.radii.detach()
        self.origin = invert_pose(view.T_cam_from_1.to(self.c0))[:3, 3]
        P = len(p)
        self.s = torch.nn.Parameter(torch.zeros(P, dtype=self.c0.dtype))
        self.w = torch.nn.Parameter(torch.zeros(P, 3, dtype=self.c0.dtype))
        self.rho = torch.nn.Parameter(torch.zeros(P, 2, dtype=self.c0.dtype))

    def forward(self) -> tuple[Tensor, Tensor, Tensor]:
        centers = (
            self.origin + (self.c0 - self.origin) * torch.exp(MAX_LOG_DEPTH * torch.tanh(self.s))[:, None]
        )
        half = 0.5 * MAX_ROTATION * torch.tanh(self.w)
        dq = torch.cat([torch.ones_like(half[:, :1]), half], dim=1)
        quats = quat_normalize(quat_mul(quat_normalize(dq), self.q0))
        radii = self.r0 * torch.exp(MAX_LOG_RADIUS * torch.tanh(self.rho))
        return centers, quats, radii


def _box3(x: Tensor) -> Tensor:
    """3x3 mean of a reflection-padded [1, C, h + 2, w + 2] map -> [1, C, h, w] (separable shifted sums:
    several times faster than avg_pool2d on CPU, forward and backward)."""
    r = x[..., :-2, :] + x[..., 1:-1, :] + x[..., 2:, :]
    return (r[..., :-2] + r[..., 1:-1] + r[..., 2:]) / 9


def _ssim_dist(x: Tensor, y: Tensor) -> Tensor:
    """(1 - SSIM) / 2 per pixel on 3x3 windows.  x, y: [1, C, h, w] -> [1, C, h, w]."""
    C = x.shape[1]
    xy = F.pad(torch.cat([x, y]), (1, 1, 1, 1), mode="reflect")  # [2, C, h + 2, w + 2]
    x, y = xy[:1], xy[1:]
    stats = _box3(torch.cat([x, y, x * x, y * y, x * y], dim=1))
    mx, my, xx, yy, xy_ = stats.split(C, dim=1)
    sx, sy, sxy = xx - mx * mx, yy - my * my, xy_ - mx * my
    c1, c2 = 0.01**2, 0.03**2
    ssim = ((2 * mx * my + c1) * (2 * sxy + c2)) / ((mx * mx + my * my + c1) * (sx + sy + c2))
    return ((1 - ssim) / 2).clamp(0, 1)


def photometric_error(a: Tensor, b: Tensor) -> Tensor:
    """monodepth2's per-pixel error between images [3, h, w] -> [h, w]."""
    ssim = _ssim_dist(a[None], b[None])[0].mean(0)
    return SSIM_WEIGHT * ssim + (1 - SSIM_WEIGHT) * (a - b).abs().mean(0)


def _pixel_rays(K: Tensor, h: int, w: int) -> Tensor:
    v, u = torch.meshgrid(torch.arange(h, dtype=K.dtype), torch.arange(w, dtype=K.dtype), indexing="ij")
    return torch.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], torch.ones_like(u)], -1)


def _sample(img: Tensor, uv: Tensor) -> Tensor:
    """Bilinear samples of img [C, h, w] at pixel coordinates uv [..., 2] (integer pixel centres)."""
    h, w = img.shape[-2:]
    grid = torch.stack([2 * uv[..., 0] / (w - 1) - 1, 2 * uv[..., 1] / (h - 1) - 1], -1)
    return F.grid_sample(img[None], grid[None].to(img.dtype), align_corners=True, padding_mode="border")[0]


def warp_loss(
    depth: Tensor, valid: Tensor, src: RefineView, dst: RefineView, rays: Tensor, static: Tensor | None
) -> Tensor:
    """Photometric loss of `src`'s rendered depth: src pixels warped into dst's photo (see module doc)."""
    h, w = depth.shape
    T = dst.T_cam_from_1.to(depth) @ invert_pose(src.T_cam_from_1.to(depth))
    X = rays * depth[..., None]
    Y = X @ T[:3, :3].T + T[:3, 3]
    z = Y[..., 2]
    K = dst.K.to(depth)
    zc = z.clamp_min(1e-3)
    uv = torch.stack([K[0, 0] * Y[..., 0] / zc + K[0, 2], K[1, 1] * Y[..., 1] / zc + K[1, 2]], -1)
    H2, W2 = dst.image.shape[-2:]
    inside = (
        (z > 1e-3) & (uv[..., 0] >= 0) & (uv[..., 0] <= W2 - 1) & (uv[..., 1] >= 0) & (uv[..., 1] <= H2 - 1)
    )
    warped = _sample(dst.image.to(depth), uv)
    err = photometric_error(warped, src.image.to(depth))
    if static is not None:  # auto-mask: keep pixels the warp explains better than no motion does
        inside = inside & (err.detach() < static)
    m = (valid & inside).to(depth)
    return (err * m).sum() / m.sum().clamp_min(1.0)


def _point_loss(depth: Tensor, valid: Tensor, view: RefineView) -> Tensor:
    if view.target_px is None or view.target_z is None or not len(view.target_z) or view.target_weight <= 0:
        return depth.new_zeros(())
    px = view.target_px.to(depth)[None]  # [1, M, 2]: a 1 x M "image" of sample points
    d = _sample(depth[None], px)[0, 0]
    ok = _sample(valid[None].to(depth), px)[0, 0] > 0.999
    rel = (d / view.target_z.to(depth) - 1).abs()
    m = ok.to(depth)
    return view.target_weight * (rel * m).sum() / m.sum().clamp_min(1.0)


def _render(
    prim: tuple[Tensor, Tensor, Tensor], view: RefineView, backend: str | None
) -> tuple[Tensor, Tensor]:
    from plana3r_core.render import alpha_normalised_depth, render_primitives

    centers, quats, radii = prim
    h, w = view.image.shape[-2:]
    r = render_primitives(centers, quats, radii, view.K.to(centers), view.T_cam_from_1.to(centers), h, w,
                          backend=backend)  # fmt: skip
    return alpha_normalised_depth(r, MIN_ALPHA), r.alpha.detach() > MIN_ALPHA


def _normal_prior(quats: Tensor, n0: Tensor) -> Tensor:
    """Mean 1 - cos between the normals of `quats` and the network's normals n0."""
    n = quat_to_rotmat(quats)[..., 2]
    return (1 - (n * n0).sum(-1)).mean() if len(n) else n.new_zeros(())


def downscaled(view: RefineView, long_side: int) -> RefineView:
    """The view at an integer downscale f = max(1, long side // long_side): photo average-pooled, K and target
    pixels mapped exactly (integer pixel centres: u' = (u + 0.5) / f - 0.5).  Tensors are fresh copies
    (usable by autograd even when the inputs were made under inference mode)."""
    f = max(1, max(view.image.shape[-2:]) // long_side)
    image = F.avg_pool2d(view.image.clone()[None], f)[0] if f > 1 else view.image.clone()
    A = torch.tensor([[1 / f, 0, 0.5 / f - 0.5], [0, 1 / f, 0.5 / f - 0.5], [0, 0, 1]], dtype=view.K.dtype)
    px = None if view.target_px is None else (view.target_px.clone() + 0.5) / f - 0.5
    prims = replace(view.prims, centers=view.prims.centers.clone(), quats=view.prims.quats.clone(),
                    radii=view.prims.radii.clone())  # fmt: skip
    z = None if view.target_z is None else view.target_z.clone()
    K = A.to(view.K) @ view.K.clone()
    return replace(view, image=image, K=K, T_cam_from_1=view.T_cam_from_1.clone(), prims=prims, target_px=px,
                   target_z=z)  # fmt: skip


def refine_pair(
    view1: RefineView,
    view2: RefineView,
    *,
    steps: int | None = None,
    long_side: int | None = None,
    backend: str | None = None,
) -> tuple[Primitives, Primitives, dict]:
    """Refined copies of both views' primitives and the loss before/after (see the module docstring).

    steps, long_side: None = the module's STEPS, LONG_SIDE."""
    steps = STEPS if steps is None else steps
    long_side = LONG_SIDE if long_side is None else long_side
    with torch.inference_mode(False), torch.enable_grad():
        views = (downscaled(view1, long_side), downscaled(view2, long_side))
        params = [_Params(v) for v in views]
        rays = [_pixel_rays(v.K.to(p.c0), *v.image.shape[-2:]) for v, p in zip(views, params, strict=True)]
        normals0 = [quat_to_rotmat(p.q0)[..., 2] for p in params]
        static = [None, None]
        if views[0].image.shape == views[1].image.shape:
            with torch.no_grad():
                static[0] = photometric_error(views[1].image, views[0].image)
                static[1] = photometric_error(views[0].image, views[1].image)
        opt = torch.optim.Adam([t for p in params for t in p.parameters()], lr=LR)
        history = []
        for step in range(steps + 1):
            opt.zero_grad(set_to_none=True)
            loss = params[0].c0.new_zeros(())
            for i, (v, p) in enumerate(zip(views, params, strict=True)):
                if not len(v.prims):
                    continue
                prim = p()
                depth, valid = _render(prim, v, backend)
                loss = loss + warp_loss(depth, valid, v, views[1 - i], rays[i], static[i])
                loss = (
                    loss
                    + W_POINTS * _point_loss(depth, valid, v)
                    + W_NORMAL * _normal_prior(prim[1], normals0[i])
                )
            history.append(float(loss.detach()))
            if step == steps or not loss.requires_grad:
                break
            loss.backward()
            opt.step()
        if history[-1] >= history[0]:  # no improvement: keep the network's primitives
            return view1.prims, view2.prims, {"loss_first": history[0], "loss_last": history[0], "steps": 0}
        out = []
        with torch.no_grad():
            for v, p in zip(views, params, strict=True):
                c, q, r = (t.detach() for t in p())
                out.append(replace(v.prims, centers=c, quats=q, radii=r))
    return out[0], out[1], {"loss_first": history[0], "loss_last": history[-1], "steps": len(history) - 1}
