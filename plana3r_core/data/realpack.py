"""The real training split packed into one small `.npz`, and training samples drawn from it.

    python -m plana3r_core.data.realpack ../shared/data/real runs/real-train.npz --max-mb 16   # pack (≈ 9 MB)

Packing (`pack_training_split`) reads every frame of the training items of `split.training_pairs`, scales it
to cover PACK_SCALE × the network size (one scale for both axes) and centre-crops it there, with exact
intrinsics (`prepare.resize_crop_to`); colour is stored as JPEG (quality 95), depth as uint16 millimetres
(nearest-pixel resampling, 0 = invalid), and plane pseudo-labels fitted to the depth (`planefit.fit_planes`)
as uint8 ids with each plane's normal.  It refuses a split whose training frames meet an evaluation pair
(`split.assert_disjoint`).

Sampling (`PackedReal.sample(key)`) is a pure function of an integer key (the trainer passes step, rank and
slot), so a resumed run draws exactly the same real samples.  Each sample: a source (SOURCE_WEIGHTS), an
item of that source, then per view an independent random crop of 1/PACK_SCALE..1 of the packed frame
resized to the network size (a zoom of up to PACK_SCALE: new focal lengths, K exact), and a small exposure /
white-balance jitter.  Normals: the fitted plane's normal on pseudo-labelled pixels, elsewhere the local
window fit of the depth (`prepare.window_normals`, 0 at edges and clutter; normals in the camera frame do not
change under crops and zooms).  Keys and dtypes are those of `synthetic.generate_pair`; `seed` is −1 − item
(real samples have negative seeds); `plane_id` holds the pseudo-labels (0 = none; view 2's ids are offset by
PLANE_ID_VIEW2_OFFSET: planes are not matched across views).
"""

from __future__ import annotations

import io
import logging
import sys
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from plana3r_core.data.prepare import crop_resize, resize_crop_to, window_normals
from plana3r_core.data.real import DataFormatError, load_scene
from plana3r_core.data.split import SOURCES, assert_disjoint, evaluation_pairs, pair_keys, training_pairs

log = logging.getLogger(__name__)

PACK_SCALE = 1.25  # packed frames are this much larger than the network input (room for zoom crops)
SOURCE_WEIGHTS = {"hololens_dvmvs": 0.55, "tum_fr3_long_office": 0.3}  # the rest: NYU single views,
NYU_WEIGHT = 0.15  # shared by the NYU sources (8 frames in all)
JPEG_QUALITY = 95
NORMAL_RADIUS = 3  # window_normals radius at the network size (7×7 window)
PLANE_ID_VIEW2_OFFSET = 1000


def pack_training_split(root: str | Path, out: str | Path, width: int = 256, height: int = 192) -> dict:
    """Pack the training split of the real data under `root` into `out` (.npz).  Returns a summary."""
    from plana3r_core.data.planefit import fit_planes  # scipy: only needed to pack

    root = Path(root)
    train = training_pairs(root)
    assert_disjoint(train, evaluation_pairs(root))
    if not train:
        raise DataFormatError(f"{root}: no training frames of the split found")
    pw, ph = round(width * PACK_SCALE), round(height * PACK_SCALE)
    index: dict[tuple[str, str, str], int] = {}
    jpegs, depths, Ks, poses, has_depth, labels, plane_normals = [], [], [], [], [], [], []
    scenes = {}
    for ref in train:
        for key, fid in zip(pair_keys(ref), (ref.frame0, ref.frame1), strict=True):
            if key in index:
                continue
            if ref.scene_dir not in scenes:
                scenes[ref.scene_dir] = load_scene(ref.scene_dir)
            sc = scenes[ref.scene_dir]
            rgb, depth, K = sc.read(fid)
            img, d, K2 = resize_crop_to(rgb, depth, K, pw, ph)
            buf = io.BytesIO()
            arr = (img.permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
            Image.fromarray(arr).save(buf, format="JPEG", quality=JPEG_QUALITY)
            jpegs.append(np.frombuffer(buf.getvalue(), np.uint8))
            dm = np.zeros((ph, pw), np.uint16) if d is None else np.clip(d.numpy() * 1000 + 0.5, 0, 65535)
            depths.append(dm.astype(np.uint16))
            Ks.append(K2)
            T = sc.frames[fid].T_world_from_cam
            poses.append(np.full((4, 4), np.nan) if T is None else T)
            has_depth.append(d is not None)
            fit = fit_planes(dm.astype(np.float64) / 1000.0, K2, seed=len(index))
            labels.append(fit.labels.astype(np.uint8))
            pn = np.zeros((256, 3), np.float32)
            pn[1 : 1 + len(fit.normals)] = fit.normals
            plane_normals.append(pn)
            index[key] = len(index)
    keys = sorted(index, key=index.get)
    items = np.array([[index[a], index[b]] for a, b in (pair_keys(r) for r in train)], np.int64)
    sources = sorted({k[0] for k in keys})
    item_source = np.array([sources.index(pair_keys(r)[0][0]) for r in train], np.int64)
    offsets = np.cumsum([0] + [len(j) for j in jpegs])
    doc = dict(
        jpeg=np.concatenate(jpegs), jpeg_offsets=offsets, depth_mm=np.stack(depths),
        K=np.stack(Ks), T_world_from_cam=np.stack(poses), has_depth=np.array(has_depth),
        frame_keys=np.array(["/".join(k) for k in keys]), items=items, item_source=item_source,
        sources=np.array(sources), size=np.array([width, height]),
        plane_labels=np.stack(labels), plane_normals=np.stack(plane_normals),
    )  # fmt: skip
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp.npz")
    np.savez_compressed(tmp, **doc)
    tmp.replace(out)
    per_source = {s: int((item_source == i).sum()) for i, s in enumerate(sources)}
    return {"frames": len(keys), "items": len(train), "per_source": per_source, "bytes": out.stat().st_size}


class PackedReal:
    """Training samples from a packed split (see the module docstring)."""

    def __init__(self, path: str | Path, width: int, height: int) -> None:
        self.path = Path(path)
        z = np.load(self.path)
        self.width, self.height = width, height
        offs = z["jpeg_offsets"]
        jp = z["jpeg"]
        self.rgb = [decode_jpeg(jp[offs[i] : offs[i + 1]]) for i in range(len(offs) - 1)]
        self.depth = torch.from_numpy(z["depth_mm"].astype(np.float32) / 1000.0)
        self.labels = torch.from_numpy(z["plane_labels"].astype(np.int64))
        self.plane_normals = torch.from_numpy(z["plane_normals"].astype(np.float32))
        self.K = z["K"].astype(np.float64)
        self.T = z["T_world_from_cam"].astype(np.float64)
        self.items = z["items"]
        self.item_source = z["item_source"]
        self.sources = [str(s) for s in z["sources"]]
        self.frame_keys = [str(k) for k in z["frame_keys"]]
        pw, ph = self.depth.shape[-1], self.depth.shape[-2]
        if pw < width or ph < height:
            raise DataFormatError(f"{self.path}: packed {pw}x{ph} frames are smaller than {width}x{height}")
        present = np.array([(self.item_source == i).any() for i in range(len(self.sources))])
        rest = [s for s, p in zip(self.sources, present, strict=True) if p and s not in SOURCE_WEIGHTS]
        others = max(len(rest), 1)
        w = np.array([SOURCE_WEIGHTS.get(s, NYU_WEIGHT / others) for s in self.sources], float) * present
        self.source_p = w / w.sum()
        self.by_source = [np.flatnonzero(self.item_source == i) for i in range(len(self.sources))]

    def __len__(self) -> int:
        return len(self.items)

    def _view(self, f: int, rng: np.random.Generator):
        ph, pw = self.depth.shape[-2:]
        zoom = rng.uniform(1.0, min(pw / self.width, ph / self.height))
        cw = min(pw, max(self.width, round(pw / zoom)))
        ch = min(ph, max(self.height, round(cw * self.height / self.width)))
        x0 = int(rng.integers(0, pw - cw + 1))
        y0 = int(rng.integers(0, ph - ch + 1))
        box = (x0, y0, cw, ch)
        stacked = torch.stack([self.depth[f], self.labels[f].float()])  # resampled together (nearest)
        img, dl, K = crop_resize(self.rgb[f], stacked, self.K[f], box, self.width, self.height)
        d, lab = dl[0], dl[1].long()
        gain = float(np.exp(rng.normal(0.0, 0.12)))
        wb = torch.as_tensor(np.exp(rng.normal(0.0, 0.04, 3)), dtype=img.dtype)[:, None, None]
        img = (img * gain * wb).clamp(0, 1)
        Kt = torch.as_tensor(K, dtype=torch.float32)
        normal = window_normals(d, Kt, NORMAL_RADIUS)
        planar = lab > 0
        normal = torch.where(planar[None], self.plane_normals[f][lab].permute(2, 0, 1), normal)
        return img, d, normal, Kt, lab

    def sample(self, key: list[int] | tuple[int, ...]) -> dict[str, torch.Tensor]:
        rng = np.random.default_rng([0x7EA1, *[int(k) for k in key]])
        s = int(rng.choice(len(self.sources), p=self.source_p))
        item = int(rng.choice(self.by_source[s]))
        a, b = (int(x) for x in self.items[item])
        views = [self._view(f, rng) for f in (a, b)]
        if a == b:  # single view: the same frame (and crop) twice, identity pose
            views[1] = views[0]
            T = np.stack([np.eye(4), np.eye(4)])
        else:
            T = self.T[[a, b]]
        T = torch.as_tensor(T, dtype=torch.float64)
        off = 0 if a == b else PLANE_ID_VIEW2_OFFSET  # a single view: the same planes in both
        return {
            "rgb": torch.stack([v[0] for v in views]),
            "depth": torch.stack([v[1] for v in views]),
            "normal": torch.stack([v[2] for v in views]),
            "plane_id": torch.stack([views[0][4], torch.where(views[1][4] > 0, views[1][4] + off, 0)]),
            "K": torch.stack([v[3] for v in views]),
            "T_world_from_cam": T.float(),
            "T_1_from_2": (torch.linalg.inv(T[0]) @ T[1]).float(),
            "overlap": torch.tensor(float("nan")),
            "has_depth": torch.tensor([bool((views[0][1] > 0).any()), bool((views[1][1] > 0).any())]),
            "seed": torch.tensor(-1 - item),
        }


def decode_jpeg(jpeg: np.ndarray) -> torch.Tensor:
    """One packed frame's JPEG bytes -> [3, H, W] float RGB in [0, 1]."""
    rgb = np.array(Image.open(io.BytesIO(jpeg.tobytes())).convert("RGB"))
    return torch.from_numpy(rgb).permute(2, 0, 1).float().div(255.0)


def main(argv: list[str] | None = None) -> int:
    import argparse

    p = argparse.ArgumentParser(description="pack the real training split into one .npz")
    p.add_argument("root", help="real-data root (../shared/data/real)")
    p.add_argument("out", help="output .npz")
    p.add_argument("--width", type=int, default=256)
    p.add_argument("--height", type=int, default=192)
    p.add_argument("--max-mb", type=float, default=None, help="fail (and remove the file) above this size")
    a = p.parse_args(argv)
    info = pack_training_split(a.root, a.out, a.width, a.height)
    if a.max_mb is not None and info["bytes"] > a.max_mb * 2**20:
        Path(a.out).unlink()
        sys.stderr.write(f"packed split is {info['bytes'] / 2**20:.1f} MiB, above --max-mb {a.max_mb}\n")
        return 1
    licences = {s: SOURCES[s].licence for s in info["per_source"]}
    sys.stdout.write(f"{info}\nlicences: {licences}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
