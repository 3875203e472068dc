"""Real-photo textures for the synthetic rooms (issue 17: "texture rectangles with crops of real photos").

The procedural textures of `shading.py` are clean patterns; real photos have clutter, real edges, real colour
statistics and sensor looks.  Pasting crops of real training photos onto the rectangles of a synthetic room
gives real-looking image content at *every* depth and orientation, with exact depth, normals and plane ids, so
the network cannot tie "looks like a real photo of room X" to room X's depths (run 5's failure: trained on
three real rooms, it learnt their scale and carried it to other rooms, docs/model_tiny.md).

* `PhotoBank`: square patches (PATCH × PATCH, uint8) cut from the frames of a packed real **training** split
  (`realpack`; the packer refuses frames that meet an evaluation pair, so no evaluation image ever becomes a
  texture).  The cuts are a fixed function of the pack (a seeded generator): CROPS_PER_FRAME crops per frame,
  each a square of 30–100 % of the frame's short side at a random place, area-resampled to PATCH.
* `assign_photo_textures(scene, bank_size, rng, fraction)`: each distinct material of the room (the pieces of
  one wall share theirs) becomes a photo texture with probability `fraction`, with one patch; on each of its
  rectangles the patch is upright, starts at the rectangle's corner, spans COVER of its longer side (at most
  MAX_TILE_M), like a print on the surface: a real-looking picture of clutter, edges and shading at whatever
  depth and slant the room puts it.  Only `SceneRects.photo` changes, drawn from its own generator, so rooms
  without photos are exactly those of before.
* Metric size (`--photo-metric`, `SyntheticConfig.photo_metric`): the bank also knows each patch's width in
  metres where its frame has depth (crop side in pixels × the crop's median depth / fx), and the room then
  prints every patch at that width instead of COVER of the rectangle: the keyboards, chairs and doors of the
  photos keep their real size wherever the room puts them, so that a real object's apparent size stays
  a cue for its distance (with the default sizing an object is as large as its rectangle makes it, so its
  apparent size says little about its distance; docs/model_tiny.md, "Sixth session").
* `shading.albedo` looks the patch up in the rectangle's own plane coordinates (mirrored repeat, bilinear),
  converts it to linear light (γ 2.2) and lets the room's lighting and the per-view camera effects act on it
  as on any other texture: both views of a pair see the same surface appearance.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from plana3r_core.data.scene import SceneRects

PATCH = 128  # patch side (pixels)
CROPS_PER_FRAME = 8
CROP_FRACTION = (0.3, 1.0)  # crop side / frame short side
COVER = (0.6, 1.0)  # patch side / the rectangle's longer side (the photo spans most of the surface)
MAX_TILE_M = 2.5  # ... but never more than this many metres per patch width (it repeats, mirrored, beyond)


class PhotoBank:
    """[M, 3, PATCH, PATCH] uint8 patches of real training photos, and [M] their widths in metres (NaN where
    the frame has no depth)."""

    def __init__(self, patches: Tensor, metres: np.ndarray | None = None) -> None:
        if patches.dim() != 4 or patches.shape[1] != 3 or patches.dtype != torch.uint8:
            raise ValueError(
                f"patches must be uint8 [M, 3, S, S], got {patches.dtype} {tuple(patches.shape)}"
            )
        self.patches = patches.contiguous()
        self.metres = np.full(len(patches), np.nan) if metres is None else np.asarray(metres, np.float64)
        if self.metres.shape != (len(patches),):
            raise ValueError(f"metres must have one entry per patch, got {self.metres.shape}")
        self.flat = self.patches.permute(0, 2, 3, 1).reshape(-1, 3).float().div(255.0)  # [M·S·S, 3] sRGB

    def __len__(self) -> int:
        return self.patches.shape[0]

    @property
    def size(self) -> int:
        return self.patches.shape[-1]

    @classmethod
    def from_frames(
        cls,
        frames: list[Tensor],
        seed: int = 0,
        depths: list[Tensor] | None = None,
        focals: list[float] | None = None,
    ) -> PhotoBank:
        """Cut CROPS_PER_FRAME square patches from each [3, H, W] float frame in [0, 1].  With each frame's
        depth [H, W] (metres, 0 = none) and fx (pixels), a patch's width in metres is its side × the median
        depth of its crop / fx (NaN where less than half the crop has depth)."""
        rng = np.random.default_rng([0x9407, seed])
        out, metres = [], []
        for f, img in enumerate(frames):
            _, H, W = img.shape
            for _ in range(CROPS_PER_FRAME):
                side = max(8, round(min(H, W) * rng.uniform(*CROP_FRACTION)))
                y0 = int(rng.integers(0, H - side + 1))
                x0 = int(rng.integers(0, W - side + 1))
                crop = img[None, :, y0 : y0 + side, x0 : x0 + side]
                patch = F.interpolate(crop, size=(PATCH, PATCH), mode="area")[0]
                out.append((patch.clamp(0, 1) * 255).round().to(torch.uint8))
                width = np.nan
                if depths is not None and focals is not None:
                    d = depths[f][y0 : y0 + side, x0 : x0 + side]
                    valid = d[d > 0]
                    if valid.numel() >= d.numel() / 2:
                        width = side * float(valid.median()) / float(focals[f])
                metres.append(width)
        if not out:
            raise ValueError("no frames to cut photo patches from")
        return cls(torch.stack(out), np.array(metres))

    @classmethod
    def from_pack(cls, path: str | Path) -> PhotoBank:
        """The patches of a packed real training split (`realpack.pack_training_split`)."""
        from plana3r_core.data.realpack import decode_jpeg

        z = np.load(Path(path))
        offs, jp = z["jpeg_offsets"], z["jpeg"]
        frames = [decode_jpeg(jp[offs[i] : offs[i + 1]]) for i in range(len(offs) - 1)]
        depths = list(torch.from_numpy(z["depth_mm"].astype(np.float32) / 1000.0))
        return cls.from_frames(frames, depths=depths, focals=[float(K[0, 0]) for K in z["K"]])

    def lookup(self, index: Tensor, u: Tensor, v: Tensor) -> Tensor:
        """Bilinear sRGB colour [N, 3] of patch `index` [N] at patch coordinates (u, v) [N] in tile units
        (one tile = one patch width), mirrored-repeat outside [0, 1)."""
        S = self.size
        x = _mirror(u) * (S - 1)
        y = _mirror(v) * (S - 1)
        x0 = x.floor().clamp(0, S - 2)
        y0 = y.floor().clamp(0, S - 2)
        fx, fy = (x - x0)[:, None], (y - y0)[:, None]
        base = index.long() * S * S
        ix, iy = x0.long(), y0.long()

        def g(yy: Tensor, xx: Tensor) -> Tensor:
            return self.flat[base + yy * S + xx]

        top = g(iy, ix) * (1 - fx) + g(iy, ix + 1) * fx
        bot = g(iy + 1, ix) * (1 - fx) + g(iy + 1, ix + 1) * fx
        return top * (1 - fy) + bot * fy


def _mirror(t: Tensor) -> Tensor:
    """Triangle wave: [0, 1] → [0, 1] forward, [1, 2] → back, period 2 (seamless tiling)."""
    m = torch.remainder(t, 2.0)
    return torch.where(m <= 1.0, m, 2.0 - m)


_BANKS: dict[str, PhotoBank] = {}


def photo_bank(path: str | Path) -> PhotoBank:
    """The bank of a packed split, built once per process (training workers each build their own)."""
    key = str(Path(path).resolve())
    if key not in _BANKS:
        _BANKS[key] = PhotoBank.from_pack(key)
    return _BANKS[key]


def assign_photo_textures(
    scene: SceneRects,
    bank_size: int,
    rng: np.random.Generator,
    fraction: float,
    metres: np.ndarray | None = None,
) -> SceneRects:
    """`scene` with `photo` set: per rectangle (patch, metres per patch width, origin u, origin v in the
    rectangle's plane coordinates); −1 as patch = no photo.  The other fields are shared, not copied.
    With `metres` (the bank's patch widths), only patches of known width are drawn and each is printed at
    its width; without, at COVER of the rectangle's longer side (at most MAX_TILE_M)."""
    if bank_size <= 0 or fraction <= 0:
        return scene
    _, which = np.unique(scene.material, axis=0, return_inverse=True)
    which = which.reshape(-1)
    n = int(which.max()) + 1
    use = rng.random(n) < fraction
    hu, hv = scene.half[:, 0], scene.half[:, 1]
    if metres is None:
        patch = rng.integers(0, bank_size, n)
        cover = rng.uniform(*COVER, n)[which]
        tile = np.minimum(2 * np.maximum(hu, hv) * cover, MAX_TILE_M)
    else:
        known = np.flatnonzero(np.isfinite(metres[:bank_size]))
        if len(known) == 0:
            raise ValueError("metric photo textures need patches of known width (frames with depth)")
        patch = known[rng.integers(0, len(known), n)]
        tile = metres[patch][which]
    photo = np.stack([np.where(use, patch, -1)[which], tile, -hu, hv], -1)  # origin: the (−u, +v) corner
    return dataclasses.replace(scene, photo=photo.astype(np.float64))
