"""Readers for real RGB-D captures and two-view pair sampling by overlap.

Two layouts:

* the `scene.json` layout of ../shared/data/real (`<source>/<scene>/scene.json`, `rgb/`, `depth/` uint16 mm,
  `T_world_from_cam` camera-to-world; `<source>/pairs_index.json` with per-pair covisibility);
* a ScanNet export folder (`color/<i>.jpg`, `depth/<i>.png` (mm), `pose/<i>.txt` (4x4 camera-to-world),
  `intrinsic/intrinsic_color.txt`, `intrinsic/intrinsic_depth.txt`).

Both give a `RealScene`; `RealPairs` turns pair references into the same sample dict as the synthetic
generator.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from PIL import Image
from torch.utils.data import Dataset

from plana3r_core.data.prepare import NetworkSize, normals_from_depth, overlap_fraction, resize_crop

log = logging.getLogger(__name__)


class DataFormatError(ValueError):
    """A data folder does not follow the expected layout."""


@dataclass
class Frame:
    id: str
    rgb: Path
    depth: Path | None
    T_world_from_cam: np.ndarray | None  # [4, 4] camera-to-world, metres


@dataclass
class RealScene:
    root: Path
    source: str
    name: str
    K: np.ndarray  # intrinsics of the rgb images
    K_depth: (
        np.ndarray | None
    )  # intrinsics of the depth maps when they differ (ScanNet); rgb is then resampled
    depth_size: tuple[int, int] | None  # (W, H) of the depth maps when they differ
    depth_scale: float
    frames: dict[str, Frame] = field(default_factory=dict)

    def read(self, frame_id: str) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
        """(rgb [H, W, 3] uint8, depth [H, W] metres or None, K) with rgb and depth on one pixel grid."""
        try:
            f = self.frames[frame_id]
        except KeyError:
            raise DataFormatError(f"{self.root}: no frame {frame_id!r}") from None
        img = Image.open(f.rgb).convert("RGB")
        K = self.K
        if self.K_depth is not None and self.depth_size is not None:
            # register colour to the depth camera (same optical centre, different K): remap colour pixels
            img = _remap_intrinsics(np.asarray(img), self.K, self.K_depth, self.depth_size)
            K = self.K_depth
        rgb = np.asarray(img, np.uint8)
        depth = None
        if f.depth is not None:
            depth = np.asarray(Image.open(f.depth), np.float32) / self.depth_scale
        return rgb, depth, K


def _remap_intrinsics(
    rgb: np.ndarray, K_src: np.ndarray, K_dst: np.ndarray, size: tuple[int, int]
) -> np.ndarray:
    import cv2

    W, H = size
    u, v = np.meshgrid(np.arange(W, dtype=np.float32), np.arange(H, dtype=np.float32))
    x = (u - K_dst[0, 2]) / K_dst[0, 0]
    y = (v - K_dst[1, 2]) / K_dst[1, 1]
    mu = (K_src[0, 0] * x + K_src[0, 2]).astype(np.float32)
    mv = (K_src[1, 1] * y + K_src[1, 2]).astype(np.float32)
    return cv2.remap(
        np.ascontiguousarray(rgb), mu, mv, interpolation=cv2.INTER_AREA, borderMode=cv2.BORDER_REPLICATE
    )


def load_scene_json(scene_dir: str | Path) -> RealScene:
    root = Path(scene_dir)
    meta_path = root / "scene.json"
    if not meta_path.is_file():
        raise DataFormatError(f"{root}: scene.json not found")
    try:
        m = json.loads(meta_path.read_text())
        K = np.asarray(m["K"], float)
        frames = {}
        for fr in m["frames"]:
            T = fr.get("T_world_from_cam")
            frames[str(fr["id"])] = Frame(
                id=str(fr["id"]),
                rgb=root / fr["rgb"],
                depth=root / fr["depth"] if fr.get("depth") else None,
                T_world_from_cam=np.asarray(T, float) if T is not None else None,
            )
    except (KeyError, TypeError, ValueError) as e:
        raise DataFormatError(f"{meta_path}: malformed scene.json ({e})") from e
    K_depth = np.asarray(m["K_depth"], float) if m.get("K_depth") is not None else None
    size = (int(m["depth_width"]), int(m["depth_height"])) if K_depth is not None else None
    return RealScene(
        root=root,
        source=str(m.get("source", "")),
        name=str(m.get("scene", root.name)),
        K=K,
        K_depth=K_depth,
        depth_size=size,
        depth_scale=float(m.get("depth_scale", 1000.0)),
        frames=frames,
    )


def load_scannet_folder(scene_dir: str | Path) -> RealScene:
    """A ScanNet export (`color/`, `depth/`, `pose/`, `intrinsic/`).

    Frames with a non-finite pose get None."""
    root = Path(scene_dir)
    for sub in ("color", "depth", "pose", "intrinsic"):
        if not (root / sub).is_dir():
            raise DataFormatError(f"{root}: not a ScanNet folder (missing {sub}/)")
    K = np.loadtxt(root / "intrinsic" / "intrinsic_color.txt")[:3, :3]
    K_depth = np.loadtxt(root / "intrinsic" / "intrinsic_depth.txt")[:3, :3]
    frames = {}
    for c in sorted(root.glob("color/*.jpg"), key=lambda p: (len(p.stem), p.stem)):
        fid = c.stem
        d = root / "depth" / f"{fid}.png"
        p = root / "pose" / f"{fid}.txt"
        T = np.loadtxt(p).reshape(4, 4) if p.is_file() else None
        if T is not None and not np.isfinite(T).all():
            T = None
        frames[fid] = Frame(id=fid, rgb=c, depth=d if d.is_file() else None, T_world_from_cam=T)
    if not frames:
        raise DataFormatError(f"{root}: no color/*.jpg frames")
    first = (
        next(f.depth for f in frames.values() if f.depth is not None)
        if any(f.depth for f in frames.values())
        else None
    )
    size = Image.open(first).size if first is not None else None
    same = size is None or Image.open(next(iter(frames.values())).rgb).size == size
    return RealScene(
        root=root,
        source="scannet",
        name=root.name,
        K=K,
        K_depth=None if same else K_depth,
        depth_size=None if same else size,
        depth_scale=1000.0,
        frames=frames,
    )


def load_scene(scene_dir: str | Path) -> RealScene:
    root = Path(scene_dir)
    if (root / "scene.json").is_file():
        return load_scene_json(root)
    return load_scannet_folder(root)


@dataclass(frozen=True)
class PairRef:
    scene_dir: Path
    frame0: str
    frame1: str
    overlap: float | None = None  # covisibility of frame 0 in frame 1 (None = unknown)
    baseline_m: float | None = None
    rot_deg: float | None = None


def read_pairs_index(source_dir: str | Path, require_depth: bool = True) -> list[PairRef]:
    """Pairs of a `scene.json`-layout source from its pairs_index.json (only pairs with poses; with
    `require_depth` only pairs where both frames have depth)."""
    source = Path(source_dir)
    path = source / "pairs_index.json"
    if not path.is_file():
        raise DataFormatError(f"{source}: pairs_index.json not found")
    refs = []
    scenes: dict[str, RealScene] = {}
    for p in json.loads(path.read_text())["pairs"]:
        name = str(p["scene"])
        if name not in scenes:
            scenes[name] = load_scene(source / name)
        sc = scenes[name]
        f0, f1 = sc.frames.get(str(p["frame0"])), sc.frames.get(str(p["frame1"]))
        if f0 is None or f1 is None or f0.T_world_from_cam is None or f1.T_world_from_cam is None:
            continue
        if require_depth and (f0.depth is None or f1.depth is None):
            continue
        refs.append(
            PairRef(source / name, f0.id, f1.id, p.get("covis_0in1"), p.get("baseline_m"), p.get("rot_deg"))
        )
    return refs


def compute_pairs(scene: RealScene, max_gap: int = 10, step: int = 8) -> list[PairRef]:
    """Pairs of posed frames with depth (index gap ≤ max_gap) with their overlap computed from depth + pose,
    for folders without a pairs index (e.g. ScanNet exports)."""
    ids = [f.id for f in scene.frames.values() if f.depth is not None and f.T_world_from_cam is not None]
    cache: dict[str, tuple[torch.Tensor, torch.Tensor]] = {}

    def get(fid: str):
        if fid not in cache:
            _, d, K = scene.read(fid)
            cache[fid] = (torch.from_numpy(d), torch.as_tensor(K, dtype=torch.float32))
        return cache[fid]

    refs = []
    for i, a in enumerate(ids):
        for b in ids[i + 1 : i + 1 + max_gap]:
            Ta, Tb = scene.frames[a].T_world_from_cam, scene.frames[b].T_world_from_cam
            T_b_from_a = torch.as_tensor(np.linalg.inv(Tb) @ Ta, dtype=torch.float32)
            (da, Ka), (db, Kb) = get(a), get(b)
            ov = overlap_fraction(da, Ka, db, Kb, T_b_from_a, step=step, rel_tol=0.05)
            R = T_b_from_a[:3, :3].double()
            ang = float(torch.rad2deg(torch.arccos(((R.trace() - 1) / 2).clamp(-1, 1))))
            refs.append(PairRef(scene.root, a, b, ov, float(T_b_from_a[:3, 3].norm()), ang))
    return refs


def sample_by_overlap(
    refs: list[PairRef],
    n: int,
    rng: np.random.Generator,
    min_overlap: float = 0.05,
    max_overlap: float = 1.0,
    bins: int = 5,
) -> list[PairRef]:
    """Up to n pairs spread evenly over overlap bins in [min_overlap, max_overlap] (pairs of unknown
    overlap are treated as one extra bin)."""
    edges = np.linspace(min_overlap, max_overlap, bins + 1)
    groups: list[list[PairRef]] = [[] for _ in range(bins + 1)]
    for r in refs:
        if r.overlap is None:
            groups[bins].append(r)
        elif min_overlap <= r.overlap <= max_overlap:
            groups[min(int(np.searchsorted(edges, r.overlap, side="right")) - 1, bins - 1)].append(r)
    groups = [g for g in groups if g]
    for g in groups:
        rng.shuffle(g)
    out: list[PairRef] = []
    k = 0
    while len(out) < n and any(k < len(g) for g in groups):
        out.extend(g[k] for g in groups if k < len(g) and len(out) < n)
        k += 1
    return out


class RealPairs(Dataset):
    """Pair references → sample dicts (same keys as `generate_pair`; `plane_id` is 0 = unknown, normals come
    from the depth map, `has_depth` [2] tells which views have GT depth)."""

    def __init__(self, refs: list[PairRef], size: NetworkSize | None = None) -> None:
        self.refs = list(refs)
        self.size = size or NetworkSize()
        self._scenes: dict[Path, RealScene] = {}

    def __len__(self) -> int:
        return len(self.refs)

    def scene(self, path: Path) -> RealScene:
        if path not in self._scenes:
            self._scenes[path] = load_scene(path)
        return self._scenes[path]

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        ref = self.refs[i]
        sc = self.scene(ref.scene_dir)
        views = []
        for fid in (ref.frame0, ref.frame1):
            rgb, depth, K = sc.read(fid)
            img, d, K2 = resize_crop(rgb, depth, K, self.size)
            has = d is not None
            if d is None:
                d = torch.zeros(img.shape[1:])
            Kt = torch.as_tensor(K2, dtype=torch.float32)
            views.append((img, d, normals_from_depth(d, Kt), Kt, has, sc.frames[fid].T_world_from_cam))
        if views[0][0].shape != views[1][0].shape:
            raise DataFormatError(f"{ref.scene_dir}: frames {ref.frame0}, {ref.frame1} differ in size")
        T = torch.as_tensor(np.stack([v[5] for v in views]), dtype=torch.float64)
        return {
            "rgb": torch.stack([v[0] for v in views]),
            "depth": torch.stack([v[1] for v in views]),
            "normal": torch.stack([v[2] for v in views]),
            "plane_id": torch.zeros(2, *views[0][1].shape, dtype=torch.long),
            "K": torch.stack([v[3] for v in views]),
            "T_world_from_cam": T.float(),
            "T_1_from_2": (torch.linalg.inv(T[0]) @ T[1]).float(),
            "overlap": torch.tensor(float("nan") if ref.overlap is None else ref.overlap),
            "has_depth": torch.tensor([views[0][4], views[1][4]]),
        }
