"""Pure-PyTorch planar splatting renderer: the test oracle for the compiled kernels.

Same signature and the same semantics as the compiled op (`plana3r_ext.ops.rasterize`); slower, and
memory-hungry on big scenes, but vectorised and differentiable by plain autograd.  Works on any device
and in float32 or float64 (the float64 path is what `torch.autograd.gradcheck` runs on).

Semantics (docs/renderer.md has the full statement):

* pixel (x, y) is evaluated at integer (x, y); its ray is d = ((x - cx)/fx, (y - cy)/fy, 1);
* a primitive is hit where n.d < 0 (one-sided) at camera depth z = (n.c)/(n.d) >= NEAR_Z, at metric local
  offsets u = z (a_x.d) - a_x.c and v = z (a_y.d) - a_y.c;
* alpha = phi(w) of the active axis (x if phi(w_x) < phi(w_y) strictly, else y), w = lambda (r - |offset|),
  phi(w) = 1 for w >= 0 and 2 sigmoid(w) outside; contributions with alpha < ALPHA_MIN are skipped;
* the contributors of a pixel are its hits sorted by (z, primitive index): a true per-pixel depth order;
  compositing is front to back and stops after the contributor that takes T below TRANSMITTANCE_MIN, or
  after MAX_CONTRIBUTORS contributors.

How: per band of image rows, the candidate primitives (conservative screen boxes) are evaluated densely
without autograd to find each pixel's contributors (the discrete decisions), then only those
(pixel, contributor) pairs are re-evaluated with autograd and composited.
"""

from __future__ import annotations

import torch
from plana3r_ext.common import (
    ALPHA_MIN,
    EDGE_SUPPORT,
    MAX_CONTRIBUTORS,
    NEAR_Z,
    TRANSMITTANCE_MIN,
    RasterOutput,
    to_camera_frame,
)
from torch import Tensor

_BAND_ROWS = 32
_PAIR_BUDGET = 1 << 21  # (primitive, pixel) pairs evaluated at once in the decision pass


def _phi(w: Tensor) -> Tensor:
    """1 inside (w >= 0), 2 sigmoid(w) outside; the clamp keeps the unused branch's gradient finite."""
    return torch.where(w >= 0, torch.ones_like(w), 2.0 * torch.sigmoid(torch.clamp(w, max=0.0)))


def _prim_columns(c: Tensor, axes: Tensor, radii: Tensor) -> dict[str, Tensor]:
    """Per-primitive scalars the per-pixel math needs ([P] each), in the order the C++ header uses."""
    ax, ay, n = axes[..., 0], axes[..., 1], axes[..., 2]
    dot = lambda a, b: a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1] + a[:, 2] * b[:, 2]  # noqa: E731
    return {
        "n0": n[:, 0], "n1": n[:, 1], "n2": n[:, 2], "nc": dot(n, c),
        "ax0": ax[:, 0], "ax1": ax[:, 1], "ax2": ax[:, 2], "cax": dot(ax, c),
        "ay0": ay[:, 0], "ay1": ay[:, 1], "ay2": ay[:, 2], "cay": dot(ay, c),
        "rx": radii[:, 0], "ry": radii[:, 1],
    }  # fmt: skip


def _hit(p: dict[str, Tensor], dx: Tensor, dy: Tensor, lam: float) -> tuple[Tensor, Tensor, Tensor]:
    """Depth, alpha and validity of primitive columns `p` at rays (dx, dy, 1); all broadcast together."""
    nd = p["n0"] * dx + p["n1"] * dy + p["n2"]
    facing = nd < 0
    z = p["nc"] / torch.where(facing, nd, -torch.ones_like(nd))
    u = z * (p["ax0"] * dx + p["ax1"] * dy + p["ax2"]) - p["cax"]
    v = z * (p["ay0"] * dx + p["ay1"] * dy + p["ay2"]) - p["cay"]
    phx = _phi(lam * (p["rx"] - u.abs()))
    phy = _phi(lam * (p["ry"] - v.abs()))
    alpha = torch.where(phx < phy, phx, phy)
    valid = facing & (z >= NEAR_Z) & (alpha >= ALPHA_MIN)
    return z, alpha, valid


@torch.no_grad()
def _row_ranges(c: Tensor, axes: Tensor, radii: Tensor, K: Tensor, lam: float, H: int) -> Tensor:
    """Conservative [y0, y1] pixel-row range per primitive ([P, 2] int64; y0 > y1 = never drawn).

    The support (alpha >= ALPHA_MIN) is the rectangle grown by EDGE_SUPPORT / lambda.  When a grown corner
    is nearer than NEAR_Z the range is the whole image (the exact clip lives in the compiled kernels).
    """
    grow = EDGE_SUPPORT / lam * 1.001 + 1e-6
    ext = radii + grow  # [P, 2]
    signs = torch.tensor([[1, 1], [1, -1], [-1, 1], [-1, -1]], dtype=c.dtype, device=c.device)
    corners = (
        c[:, None, :]
        + (signs[None, :, 0:1] * ext[:, None, 0:1]) * axes[:, None, :, 0]
        + (signs[None, :, 1:2] * ext[:, None, 1:2]) * axes[:, None, :, 1]
    )  # [P, 4, 3]
    z = corners[..., 2]
    fy, cy = K[1, 1], K[1, 2]
    y = fy * corners[..., 1] / z.clamp_min(NEAR_Z) + cy
    lo = torch.floor(y.min(dim=1).values).clamp(-1, H)
    hi = torch.ceil(y.max(dim=1).values).clamp(-1, H)
    near = (z < NEAR_Z).any(dim=1)
    lo = torch.where(near, torch.zeros_like(lo), lo)
    hi = torch.where(near, torch.full_like(hi, H - 1), hi)
    dead = (z < NEAR_Z).all(dim=1) | ((axes[..., 2] * c).sum(-1) >= 0)  # behind the near plane / back-facing
    lo = torch.where(dead, torch.full_like(lo, H), lo)
    return torch.stack([lo, hi], dim=1).long()


def rasterize_reference(
    centers: Tensor,  # [P, 3] world
    quats_wxyz: Tensor,  # [P, 4]
    radii: Tensor,  # [P, 2] half-extents along local x, y
    K: Tensor,  # [3, 3]
    T_cam_from_world: Tensor,  # [4, 4]
    height: int,
    width: int,
    *,
    lambda_edge: float = 1500.0,
    features: Tensor | None = None,  # [P, C]
    hard: bool = False,
) -> RasterOutput:
    """Render P rectangles into an H x W view (see the module docstring for the semantics)."""
    H, W = int(height), int(width)
    lam = float(lambda_edge)
    dtype, device = centers.dtype, centers.device
    c, axes = to_camera_frame(centers, quats_wxyz, T_cam_from_world.to(dtype))
    K = K.to(dtype)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    cols = _prim_columns(c, axes, radii)
    rows = _row_ranges(c.detach(), axes.detach(), radii.detach(), K.detach(), lam, H)
    xs = torch.arange(W, device=device, dtype=dtype)

    depth, alpha, normal, median, prim_id, feats = [], [], [], [], [], []
    for y0 in range(0, H, _BAND_ROWS):
        y1 = min(H, y0 + _BAND_ROWS)
        ys = torch.arange(y0, y1, device=device, dtype=dtype)
        dx = ((xs[None, :] - cx) / fx).expand(y1 - y0, W).reshape(-1)  # [N]
        dy = ((ys[:, None] - cy) / fy).expand(y1 - y0, W).reshape(-1)
        cand = torch.nonzero((rows[:, 0] < y1) & (rows[:, 1] >= y0)).flatten()
        band = _render_band(cols, cand, dx, dy, lam, features, hard)
        for out, val in zip((depth, alpha, normal, median, prim_id, feats), band, strict=True):
            out.append(val)

    # Keep every output connected to the inputs, so that backward works even when nothing is visible.
    anchor = 0.0 * (c.sum() + axes.sum() + radii.sum()) if torch.is_grad_enabled() else 0.0

    def rows_to_image(parts: list[Tensor], lead: tuple[int, ...] = ()) -> Tensor:
        return torch.cat(parts, dim=-1).reshape(*lead, H, W) + anchor

    C = 0 if features is None else features.shape[1]
    return RasterOutput(
        depth=rows_to_image(depth),
        alpha=rows_to_image(alpha),
        normal=rows_to_image(normal, (3,)),
        median_depth=rows_to_image(median),
        prim_id=torch.cat(prim_id).reshape(H, W),
        features=None if features is None else rows_to_image(feats, (C,)) + 0 * features.sum(),
    )


def _contributors(
    cols: dict[str, Tensor], cand: Tensor, dx: Tensor, dy: Tensor, lam: float
) -> tuple[Tensor, Tensor]:
    """Sorted contributor ids [Kb, N] (global primitive index) and their inclusion mask [Kb, N]."""
    N = dx.shape[0]
    chunk = max(1, _PAIR_BUDGET // max(1, cand.numel()))
    ids_parts, mask_parts = [], []
    with torch.no_grad():
        p = {k: v[cand][:, None] for k, v in cols.items()}
        for s in range(0, N, chunk):
            z, a, valid = _hit(p, dx[None, s : s + chunk], dy[None, s : s + chunk], lam)
            key = torch.where(valid, z, torch.full_like(z, float("inf")))
            order = torch.sort(key, dim=0, stable=True).indices[:MAX_CONTRIBUTORS]  # ties -> lower index
            a_s = torch.gather(torch.where(valid, a, torch.zeros_like(a)), 0, order)
            v_s = torch.gather(valid, 0, order)
            T_excl = torch.cumprod(torch.cat([torch.ones_like(a_s[:1]), 1 - a_s[:-1]]), dim=0)
            ids_parts.append(cand[order])
            mask_parts.append(v_s & (T_excl >= TRANSMITTANCE_MIN))
    kb = max(int(m.sum(0).max()) for m in mask_parts)
    ids = torch.cat([i[:kb] for i in ids_parts], dim=1)
    mask = torch.cat([m[:kb] for m in mask_parts], dim=1)
    return ids, mask


def _render_band(
    cols: dict[str, Tensor],
    cand: Tensor,
    dx: Tensor,
    dy: Tensor,
    lam: float,
    features: Tensor | None,
    hard: bool,
) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor, Tensor | None]:
    N = dx.shape[0]
    zeros = dx.new_zeros(N)
    C = 0 if features is None else features.shape[1]
    if cand.numel() == 0:
        f = None if features is None else features.new_zeros(C, N)
        none = torch.full((N,), -1, dtype=torch.long, device=dx.device)
        return zeros, zeros, zeros.new_zeros(3, N), zeros, none, f
    ids, mask = _contributors(cols, cand, dx, dy, lam)
    kb = ids.shape[0]
    if kb == 0:
        ids = torch.zeros(1, N, dtype=torch.long, device=dx.device)
        mask = torch.zeros(1, N, dtype=torch.bool, device=dx.device)
        kb = 1
    # Re-evaluate the chosen pairs with autograd.  Padding pairs are masked to alpha = 0.
    p = {k: v[ids] for k, v in cols.items()}
    z, a, _ = _hit(p, dx[None, :], dy[None, :], lam)
    a = torch.where(mask, a, torch.zeros_like(a))
    z = torch.where(mask, z, torch.zeros_like(z))
    n = torch.stack([p["n0"], p["n1"], p["n2"]])  # [3, Kb, N]
    T = torch.ones_like(dx)
    depth, normal, median = zeros, zeros.new_zeros(3, N), zeros
    weights = []
    for k in range(kb):
        w = a[k] * T
        weights.append(w)
        depth = depth + w * z[k]
        normal = normal + w * n[:, k]
        median = torch.where(mask[k] & (T > 0.5), z[k], median)
        T = T * (1 - a[k])
    wk = torch.stack(weights)  # [Kb, N]
    best = torch.argmax(wk.detach(), dim=0)  # first (nearest) on ties
    picked = torch.gather(ids, 0, best[None])[0]
    prim_id = torch.where(mask.any(0), picked, torch.full_like(picked, -1))
    feats = None
    if features is not None:
        if hard:
            f = features[prim_id.clamp_min(0)].T  # [C, N]
            feats = torch.where(prim_id[None] >= 0, f, torch.zeros_like(f))
        else:
            feats = torch.einsum("kn,knc->cn", wk, features[ids])
    return depth, 1 - T, normal, median, prim_id, feats
