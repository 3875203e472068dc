"""The real-data split: which real frames may be trained on and which are kept for evaluation (one owner).

The real RGB-D samples of ../shared/data/real (README there) are divided by frame:

* `hololens_dvmvs` (MIT, deep-video-mvs): frames 0–89 (index in the sequence) train, 90–99 unused (a gap),
  ≥ 100 evaluation; pairs from `pairs_index.json`.
* `tum_fr3_long_office` (CC BY 4.0, TUM RGB-D): train; pairs of posed frames with depth on at least one view.
* `nyu_slambook_weakpose` (MIT, slambook2; NYU-v2-like frames): train, single views (its poses are not GT).
* `nyu_metric3d_singleview` (BSD-2-Clause, Metric3D; NYU Depth v2 frames): train, single views.
* `demon_tum_rgbd` (CC BY 4.0, TUM RGB-D; DPSNet code MIT): evaluation, all 80 pairs.
* `tum_fr1_pairs_lucassheng` (CC BY 4.0, TUM RGB-D): evaluation, both pairs.
* `scannet_deltas`, `scannet_pairs_superglue`: excluded (non-commercial ScanNet terms); never read.

The unused gap of hololens frames 90–99 keeps near-duplicate neighbours of evaluation frames out of training.
Every function here works on the ids in `scene.json` / `pairs_index.json` only (no images are read), so the
split can be checked without the pixels (`assert_disjoint`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from plana3r_core.data.real import DataFormatError, PairRef, sample_by_overlap

TRAIN = "train"
EVAL = "eval"

HOLOLENS_TRAIN_END = 90  # frame index < 90: training
HOLOLENS_EVAL_START = 100  # frame index >= 100: evaluation
HOLOLENS_MIN_TRAIN_OVERLAP = 0.2  # training pairs of the sequence: covisibility (0 in 1) at least this
HOLOLENS_EVAL_PAIRS = 40  # evaluation pairs of the sequence, spread over overlap (seed 0)


@dataclass(frozen=True)
class SourceRule:
    role: str  # TRAIN, EVAL, "split" (by frame index), "excluded"
    licence: str
    single_view: bool = False  # trained as (img, img) with the identity pose


SOURCES: dict[str, SourceRule] = {
    "hololens_dvmvs": SourceRule("split", "MIT (ardaduz/deep-video-mvs)"),
    "tum_fr3_long_office": SourceRule(TRAIN, "CC BY 4.0 (TUM RGB-D, Sturm et al. 2012)"),
    "nyu_slambook_weakpose": SourceRule(
        TRAIN, "MIT (gaoxiang12/slambook2); NYU-v2-like Kinect frames", single_view=True
    ),
    "nyu_metric3d_singleview": SourceRule(
        TRAIN, "BSD-2-Clause (YvanYin/Metric3D); NYU Depth v2 frames", single_view=True
    ),
    "demon_tum_rgbd": SourceRule(EVAL, "CC BY 4.0 (TUM RGB-D); DPSNet code MIT"),
    "tum_fr1_pairs_lucassheng": SourceRule(EVAL, "CC BY 4.0 (TUM RGB-D)"),
    "scannet_deltas": SourceRule("excluded", "non-commercial (ScanNet terms, Magic Leap licence)"),
    "scannet_pairs_superglue": SourceRule("excluded", "non-commercial (ScanNet terms, SuperGlue licence)"),
}
EVAL_SETS = ("demon_tum_rgbd", "hololens_dvmvs", "tum_fr1_pairs_lucassheng")

FrameKey = tuple[str, str, str]  # (source, scene, frame id)


def frame_role(source: str, index: int) -> str | None:
    """TRAIN, EVAL or None (not used) for frame number `index` (order of scene.json) of a source."""
    rule = SOURCES.get(source)
    if rule is None or rule.role == "excluded":
        return None
    if rule.role == "split":
        if index < HOLOLENS_TRAIN_END:
            return TRAIN
        return EVAL if index >= HOLOLENS_EVAL_START else None
    return rule.role


@dataclass(frozen=True)
class SplitFrame:
    key: FrameKey
    scene_dir: Path
    has_depth: bool
    posed: bool


def _scenes(root: Path, source: str) -> list[Path]:
    return sorted(p for p in (root / source).iterdir() if (p / "scene.json").is_file())


def split_frames(root: str | Path) -> dict[str, list[SplitFrame]]:
    """{TRAIN: [...], EVAL: [...]} frames of every known source present under `root`."""
    root = Path(root)
    out: dict[str, list[SplitFrame]] = {TRAIN: [], EVAL: []}
    for source in SOURCES:
        if not (root / source).is_dir() or SOURCES[source].role == "excluded":
            continue
        for scene_dir in _scenes(root, source):
            try:
                meta = json.loads((scene_dir / "scene.json").read_text())
                frames = meta["frames"]
            except (OSError, KeyError, ValueError) as e:
                raise DataFormatError(f"{scene_dir}: malformed scene.json ({e})") from e
            for i, fr in enumerate(frames):
                role = frame_role(source, i)
                if role is not None:
                    key = (source, scene_dir.name, str(fr["id"]))
                    posed = fr.get("T_world_from_cam") is not None
                    out[role].append(SplitFrame(key, scene_dir, bool(fr.get("depth")), posed))
    return out


def _index_pairs(root: Path, source: str) -> list[dict]:
    path = root / source / "pairs_index.json"
    if not path.is_file():
        return []
    return json.loads(path.read_text())["pairs"]


def _ref(root: Path, source: str, p: dict) -> PairRef:
    return PairRef(
        root / source / str(p["scene"]), str(p["frame0"]), str(p["frame1"]),
        p.get("covis_0in1"), p.get("baseline_m"), p.get("rot_deg"),
    )  # fmt: skip


def pair_keys(ref: PairRef) -> tuple[FrameKey, FrameKey]:
    source, scene = ref.scene_dir.parent.name, ref.scene_dir.name
    return (source, scene, ref.frame0), (source, scene, ref.frame1)


def training_pairs(root: str | Path) -> list[PairRef]:
    """Training items: two-view pairs (both frames posed, depth on at least one) of the training frames, and
    every single-view training frame with depth as (frame, frame)."""
    root = Path(root)
    frames = {f.key: f for f in split_frames(root)[TRAIN]}
    refs: list[PairRef] = []
    for source, rule in SOURCES.items():
        if rule.role not in (TRAIN, "split") or not (root / source).is_dir():
            continue
        if rule.single_view:
            for f in frames.values():
                if f.key[0] == source and f.has_depth:
                    refs.append(PairRef(f.scene_dir, f.key[2], f.key[2], 1.0, 0.0, 0.0))
            continue
        for p in _index_pairs(root, source):
            r = _ref(root, source, p)
            a, b = (frames.get(k) for k in pair_keys(r))
            if a is None or b is None or not (a.posed and b.posed) or not (a.has_depth or b.has_depth):
                continue
            if source == "hololens_dvmvs" and (r.overlap or 0.0) < HOLOLENS_MIN_TRAIN_OVERLAP:
                continue
            refs.append(r)
    return refs


def evaluation_pairs(root: str | Path) -> dict[str, list[PairRef]]:
    """Evaluation pair sets by source: demon_tum_rgbd (all pairs), hololens_dvmvs (pairs of frames ≥ 100,
    HOLOLENS_EVAL_PAIRS spread over overlap), tum_fr1_pairs_lucassheng (all pairs)."""
    root = Path(root)
    frames = {f.key: f for f in split_frames(root)[EVAL]}
    out: dict[str, list[PairRef]] = {}
    for source in EVAL_SETS:
        refs = []
        for p in _index_pairs(root, source):
            r = _ref(root, source, p)
            a, b = (frames.get(k) for k in pair_keys(r))
            if a is not None and b is not None and a.posed and b.posed and a.has_depth and b.has_depth:
                refs.append(r)
        if source == "hololens_dvmvs":
            refs = sample_by_overlap(refs, HOLOLENS_EVAL_PAIRS, np.random.default_rng(0), 0.0, 1.0)
        if refs:
            out[source] = refs
    return out


def assert_disjoint(train: list[PairRef], evaluation: dict[str, list[PairRef]]) -> None:
    """Raise ValueError when a frame of an evaluation pair is also a frame of a training item."""
    seen = {k for r in train for k in pair_keys(r)}
    shared = sorted({k for refs in evaluation.values() for r in refs for k in pair_keys(r)} & seen)
    if shared:
        raise ValueError(f"{len(shared)} frames in both splits, e.g. {shared[:3]}")
