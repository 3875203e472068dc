"""Evaluation pair sets: held-out synthetic pairs and real RGB-D pairs, at the resolution a user would upload.

`--data` specs understood by `plana3r eval`:

* `synthetic` or `synthetic:N` — N (default 200) held-out synthetic pairs, seeds HELDOUT_SEED_BASE + i
  (training never draws seeds ≥ TRAIN_SEED_LIMIT), rendered at the model's working size;
* a source folder with `pairs_index.json` (e.g. ../shared/data/real/demon_tum_rgbd);
* the real-data root (a folder whose sub-folders are such sources): the sources of REAL_SOURCES;
* a single scene folder (`scene.json` layout or a ScanNet export): pairs computed from depth + poses;
* `split:ROOT` — the evaluation split of the real data under ROOT (`plana3r_core.data.split`:
  demon_tum_rgbd all pairs, hololens_dvmvs frames ≥ 100, tum_fr1_pairs_lucassheng), one set per source;
  `split:ROOT@SOURCE` only that source's set (e.g. `split:../shared/data/real@hololens_dvmvs`).

Real sources are subsampled by overlap (`sample_by_overlap`) to at most `max_pairs` pairs each.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from plana3r_core.data.real import (
    DataFormatError,
    PairRef,
    compute_pairs,
    load_scene,
    read_pairs_index,
    sample_by_overlap,
)
from plana3r_core.data.synthetic import HELDOUT_SEED_BASE, SyntheticConfig, generate_pair

log = logging.getLogger(__name__)

REAL_SOURCES = ("demon_tum_rgbd", "hololens_dvmvs", "tum_fr3_long_office")


@dataclass
class EvalPair:
    """One pair as uploaded: uint8 images, their K, GT depth (same pixel grid; None = no depth), GT plane
    labels (None = unknown), GT pose camera 2 → camera 1."""

    name: str
    images: list[np.ndarray]
    K: list[np.ndarray]
    depth: list[np.ndarray | None]
    labels: list[np.ndarray | None]
    T_1_from_2: np.ndarray
    overlap: float | None = None


@dataclass
class PairSet:
    name: str
    description: str
    refs: list[PairRef] | None  # real pairs; None for synthetic
    seeds: list[int] | None
    synthetic: SyntheticConfig | None = None

    def __len__(self) -> int:
        return len(self.refs) if self.refs is not None else len(self.seeds or [])

    def __iter__(self) -> Iterator[EvalPair]:
        if self.seeds is not None:
            for s in self.seeds:
                yield synthetic_eval_pair(s, self.synthetic)
            return
        scenes: dict[Path, object] = {}
        for ref in self.refs or []:
            if ref.scene_dir not in scenes:
                scenes[ref.scene_dir] = load_scene(ref.scene_dir)
            yield real_eval_pair(scenes[ref.scene_dir], ref)


def synthetic_eval_pair(seed: int, cfg: SyntheticConfig | None) -> EvalPair:
    p = generate_pair(seed, cfg)
    imgs = [(p["rgb"][v].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8) for v in range(2)]
    return EvalPair(
        name=f"synthetic-{seed}",
        images=imgs,
        K=[p["K"][v].double().numpy() for v in range(2)],
        depth=[p["depth"][v].numpy() for v in range(2)],
        labels=[p["plane_id"][v].numpy() for v in range(2)],
        T_1_from_2=p["T_1_from_2"].double().numpy(),
        overlap=float(p["overlap"]),
    )


def real_eval_pair(scene, ref: PairRef) -> EvalPair:
    imgs, Ks, depths = [], [], []
    for fid in (ref.frame0, ref.frame1):
        rgb, depth, K = scene.read(fid)
        imgs.append(rgb)
        Ks.append(np.asarray(K, float))
        depths.append(depth)
    T0 = scene.frames[ref.frame0].T_world_from_cam
    T1 = scene.frames[ref.frame1].T_world_from_cam
    T = np.linalg.inv(T0) @ T1
    # some sources store rotations in float32 (DeMoN: singular values 1 ± 2e-4); off SO(3) by that much, the
    # trace-based rotation error clips to 0 below ~1°: the nearest rotation (SVD) is the ground truth
    U, _, Vt = np.linalg.svd(T[:3, :3])
    T[:3, :3] = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    return EvalPair(
        name=f"{scene.source.split(' ')[0] if scene.source else ''}:{scene.name}:{ref.frame0}-{ref.frame1}",
        images=imgs,
        K=Ks,
        depth=depths,
        labels=[None, None],
        T_1_from_2=T,
        overlap=ref.overlap,
    )


def _source_set(path: Path, max_pairs: int, seed: int) -> PairSet:
    refs = read_pairs_index(path, require_depth=False)
    if not refs:
        raise DataFormatError(f"{path}: no posed pairs")
    with_depth = [r for r in refs if _both_depth(r)]
    # prefer pairs with depth on both views; pose-only pairs (e.g. TUM's 1 Hz RGB frames) fill up the rest
    pool = with_depth if len(with_depth) >= max_pairs else refs
    chosen = sample_by_overlap(pool, max_pairs, np.random.default_rng(seed), min_overlap=0.0, max_overlap=1.0)
    if path.name == "tum_fr3_long_office":  # depth pairs span only 1–16 mm: add the wide pose-only pairs
        wide = [r for r in refs if not _both_depth(r) and (r.baseline_m or 0) > 0.1]
        rng = np.random.default_rng(seed)
        rng.shuffle(wide)
        chosen = chosen[: max_pairs // 2] + wide[: max_pairs - max_pairs // 2]
    return PairSet(path.name, f"{len(chosen)} of {len(refs)} indexed pairs of {path}", chosen, None)


_SCENES: dict[Path, object] = {}


def _both_depth(r: PairRef) -> bool:
    if r.scene_dir not in _SCENES:
        _SCENES[r.scene_dir] = load_scene(r.scene_dir)
    sc = _SCENES[r.scene_dir]
    return sc.frames[r.frame0].depth is not None and sc.frames[r.frame1].depth is not None


def resolve(spec: str, synthetic: SyntheticConfig | None = None, max_pairs: int = 40, seed: int = 0
            ) -> list[PairSet]:  # fmt: skip
    """The pair sets named by one --data spec."""
    if spec.startswith("synthetic"):
        _, _, n = spec.partition(":")
        count = int(n) if n else 200
        if count <= 0:
            raise ValueError(f"{spec}: the number of synthetic pairs must be positive")
        seeds = [HELDOUT_SEED_BASE + i for i in range(count)]
        return [
            PairSet(
                "synthetic", f"{count} held-out synthetic pairs (seeds {seeds[0]}..)", None, seeds, synthetic
            )
        ]
    if spec.startswith("split:"):
        from plana3r_core.data.split import evaluation_pairs

        root, _, only = spec.partition(":")[2].partition("@")
        sets = evaluation_pairs(root)
        if only:
            sets = {n: r for n, r in sets.items() if n == only}
        if not sets:
            raise DataFormatError(f"--data {spec}: no evaluation-split sources found")
        return [PairSet(n, f"{len(r)} evaluation-split pairs of {n}", r, None) for n, r in sets.items()]
    path = Path(spec)
    if not path.is_dir():
        raise DataFormatError(f"--data {spec}: not a folder (nor 'synthetic[:N]')")
    if (path / "pairs_index.json").is_file():
        return [_source_set(path, max_pairs, seed)]
    if (path / "scene.json").is_file() or (path / "color").is_dir():
        sc = load_scene(path)
        refs = sample_by_overlap(compute_pairs(sc), max_pairs, np.random.default_rng(seed), 0.05, 1.0)
        return [PairSet(path.name, f"{len(refs)} pairs of {path} (overlap from depth + pose)", refs, None)]
    sources = [path / s for s in REAL_SOURCES if (path / s / "pairs_index.json").is_file()]
    if not sources:
        raise DataFormatError(f"--data {spec}: no pairs_index.json, scene.json or known sources inside")
    return [_source_set(s, max_pairs if s.name != "demon_tum_rgbd" else 80, seed) for s in sources]
