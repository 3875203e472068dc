"""Realistic renderer workloads: a room seen from inside, tiled by per-patch primitives.

The layout mimics what the Plana3R heads predict: one rectangle per image patch (a 16-pixel grid, some cells
refined into four 8-pixel cells), placed where the patch's ray meets the room (floor, ceiling, walls, a
cabinet), oriented with the surface, facing the camera, sized to cover the patch's footprint.  Used by
`plana3r bench render` and by the renderer tests ("random scenes" with real depth structure).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from plana3r_core.geometry import (
    invert_pose,
    make_pose,
    quat_mul,
    quat_normalize,
    quat_to_rotmat,
    rotmat_to_quat,
)

# Axis-aligned boxes (world = a z-forward, y-down frame like the first camera): (min, max) corners.
ROOM = ((-2.5, -1.2, -1.5), (2.5, 1.5, 5.0))
CABINET = ((-2.4, 0.6, 2.2), (-1.2, 1.5, 3.4))


@dataclass
class RoomScene:
    centers: Tensor  # [P, 3] world
    quats: Tensor  # [P, 4] (w, x, y, z)
    radii: Tensor  # [P, 2]
    K: Tensor  # [3, 3]
    T_cam_from_world: Tensor  # [4, 4]
    height: int
    width: int


def _hit_box(o: Tensor, d: Tensor, lo: Tensor, hi: Tensor, inside: bool) -> tuple[Tensor, Tensor]:
    """Ray parameter t and unit normal facing the ray origin, for rays o + t d against a box ([N])."""
    inv = 1.0 / torch.where(d.abs() < 1e-12, torch.full_like(d, 1e-12), d)
    t0 = (lo - o) * inv
    t1 = (hi - o) * inv
    tmin, tmax = torch.minimum(t0, t1), torch.maximum(t0, t1)
    if inside:  # leave the room through the nearest exit face
        t, axis = tmax.min(dim=-1)
        sign = -torch.sign(torch.gather(d, -1, axis[:, None]))[:, 0]  # inward normal
    else:
        t, axis = tmin.max(dim=-1)
        miss = t > tmax.min(dim=-1).values
        t = torch.where(miss | (t <= 0), torch.full_like(t, float("inf")), t)
        sign = -torch.sign(torch.gather(d, -1, axis[:, None]))[:, 0]  # outward normal, towards the origin
    n = torch.zeros_like(d)
    n.scatter_(-1, axis[:, None], sign[:, None])
    return t, n


def _cells(height: int, width: int, num_prims: int, gen: torch.Generator) -> tuple[Tensor, Tensor]:
    """Cell centres (pixels, [N, 2]) and sizes ([N]) of a 16-pixel grid refined to 8 pixels in places."""
    s = 16
    ys, xs = torch.meshgrid(torch.arange(height // s), torch.arange(width // s), indexing="ij")
    coarse = torch.stack([xs.flatten(), ys.flatten()], dim=-1).double() * s  # top-left corners
    n = coarse.shape[0]
    refine = 0 if num_prims <= n else min(n, -(-(num_prims - n) // 3))
    order = torch.randperm(n, generator=gen)
    fine_src, keep = coarse[order[:refine]], coarse[order[refine:]]
    offs = torch.tensor([[0, 0], [8, 0], [0, 8], [8, 8]], dtype=torch.float64)
    fine = (fine_src[:, None, :] + offs[None]).reshape(-1, 2)
    centres = torch.cat([keep + s / 2, fine + 4])
    sizes = torch.cat([torch.full((keep.shape[0],), float(s)), torch.full((fine.shape[0],), 8.0)]).double()
    if centres.shape[0] > num_prims:  # drop a few at random (gaps, as predicted primitives leave)
        pick = torch.randperm(centres.shape[0], generator=gen)[:num_prims].sort().values
        centres, sizes = centres[pick], sizes[pick]
    if centres.shape[0] < num_prims:
        raise ValueError(f"at most {centres.shape[0] * 4} primitives fit a {width}x{height} grid")
    return centres, sizes


def room_scene(num_prims: int, height: int = 384, width: int = 512, seed: int = 0) -> RoomScene:
    """A room seen from inside by a slightly rotated camera, tiled by `num_prims` primitives (float32)."""
    gen = torch.Generator().manual_seed(seed)
    f = 0.9 * width
    K = torch.tensor([[f, 0, width / 2 - 0.5], [0, f, height / 2 - 0.5], [0, 0, 1]], dtype=torch.float64)
    yaw, pitch = 0.35 * (torch.rand((), generator=gen).item() - 0.5), 0.15
    q_cam = quat_mul(
        torch.tensor([torch.cos(torch.tensor(yaw / 2)), 0, torch.sin(torch.tensor(yaw / 2)), 0]),
        torch.tensor([torch.cos(torch.tensor(pitch / 2)), torch.sin(torch.tensor(pitch / 2)), 0, 0]),
    ).double()
    R_wc = quat_to_rotmat(q_cam)
    o = torch.tensor([0.3, -0.1, 0.0], dtype=torch.float64)  # camera centre (world)
    T_world_from_cam = make_pose(R_wc, o)

    centres, sizes = _cells(height, width, num_prims, gen)
    Kinv = torch.linalg.inv(K)

    def rays(px: Tensor) -> Tensor:
        d = torch.cat([px, torch.ones_like(px[:, :1])], dim=-1) @ Kinv.T
        return d @ R_wc.T  # world directions

    d = rays(centres)
    O = o.expand_as(d)
    lo, hi = torch.tensor(ROOM[0]).double(), torch.tensor(ROOM[1]).double()
    t, n = _hit_box(O, d, lo, hi, inside=True)
    t2, n2 = _hit_box(
        O, d, torch.tensor(CABINET[0]).double(), torch.tensor(CABINET[1]).double(), inside=False
    )
    nearer = t2 < t
    t = torch.where(nearer, t2, t)
    n = torch.where(nearer[:, None], n2, n)
    X = O + t[:, None] * d
    # In-plane axes: a_x along the world axis of lowest |n| that is not the normal's axis, a_y = n x a_x.
    helper = torch.where(
        n[:, 1:2].abs() > 0.5, torch.tensor([1.0, 0, 0]).double(), torch.tensor([0, 1.0, 0]).double()
    )
    ax = torch.nn.functional.normalize(helper - (helper * n).sum(-1, keepdim=True) * n, dim=-1)
    ay = torch.cross(n, ax, dim=-1)
    R = torch.stack([ax, ay, n], dim=-1)
    # Half-extents: the patch corners' rays meet the plane; take their offsets along a_x, a_y.
    half = sizes[:, None] / 2
    ext = torch.zeros(centres.shape[0], 2, dtype=torch.float64)
    for sx, sy in ((-1, -1), (-1, 1), (1, -1), (1, 1)):
        dc = rays(centres + torch.cat([sx * half, sy * half], dim=-1))
        denom = (dc * n).sum(-1)
        tc = ((X - O) * n).sum(-1) / torch.where(denom.abs() < 1e-9, torch.full_like(denom, -1e-9), denom)
        Y = O + tc.clamp(min=0)[:, None] * dc - X
        ext = torch.maximum(ext, torch.stack([(Y * ax).sum(-1).abs(), (Y * ay).sum(-1).abs()], dim=-1))
    radii = (ext * 1.02).clamp(0.005, 1.0)
    # Jitter like a network's predictions: small tilts and offsets.
    tilt = quat_normalize(
        torch.cat([torch.ones(len(X), 1), 0.02 * torch.randn(len(X), 3, generator=gen)], -1)
    )
    quats = quat_normalize(quat_mul(rotmat_to_quat(R), tilt.double()))
    X = X + 0.005 * torch.randn(X.shape, generator=gen, dtype=torch.float64)
    return RoomScene(
        centers=X.float(),
        quats=quats.float(),
        radii=radii.float(),
        K=K.float(),
        T_cam_from_world=invert_pose(T_world_from_cam).float(),
        height=height,
        width=width,
    )
