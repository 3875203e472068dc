"""Small generated folders with the layout of the full real-data sets (scene.json, uint16 mm depth PNGs,
pairs_index.json) for the split, reader and packing tests: every frame shows the plane
0.1·x − 0.2·y + z = 2.5 m with a colour that encodes the pixel's ray."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from PIL import Image

# (source, scene names, frame ids per scene, which have depth, which are posed, W, H, K) like the real folders
K_TUM3 = [[535.4, 0, 320.1], [0, 539.2, 247.6], [0, 0, 1]]
K_TUM1 = [[517.3, 0, 318.6], [0, 516.5, 255.3], [0, 0, 1]]
K_HOLO = [[495.568, 0, 269.503], [0, 495.482, 169.194], [0, 0, 1]]
K_DEMON = [[570.0, 0, 320.0], [0, 570.0, 240.0], [0, 0, 1]]
K_NYU = [[518.858, 0, 325.582], [0, 519.470, 253.736], [0, 0, 1]]
SOURCES_GEOMETRY = {
    "demon_tum_rgbd": (640, 480, K_DEMON),
    "hololens_dvmvs": (540, 360, K_HOLO),
    "tum_fr3_long_office": (640, 480, K_TUM3),
    "tum_fr1_pairs_lucassheng": (640, 480, K_TUM1),
    "nyu_slambook_weakpose": (640, 480, K_NYU),
    "nyu_metric3d_singleview": (640, 480, K_NYU),
}


def _pose(i: int) -> list[list[float]]:
    T = np.eye(4)
    T[0, 3] = 0.05 * i
    return T.tolist()


def _write_scene(d: Path, source: str, ids: list[str], depth: list[bool], posed: list[bool], W: int, H: int,
                 K, images: bool) -> None:  # fmt: skip
    (d / "rgb").mkdir(parents=True, exist_ok=True)
    (d / "depth").mkdir(exist_ok=True)
    frames = []
    for i, fid in enumerate(ids):
        fr = {"id": fid, "rgb": f"rgb/{fid}.png", "depth": f"depth/{fid}.png" if depth[i] else None,
              "T_world_from_cam": _pose(i) if posed[i] else None}  # fmt: skip
        frames.append(fr)
        if images:
            rgb, dm = _plane_frame(W, H, np.asarray(K, float))
            Image.fromarray(rgb).save(d / fr["rgb"])
            if depth[i]:
                Image.fromarray(dm).save(d / fr["depth"])
    meta = {"source": source, "scene": d.name, "width": W, "height": H, "K": K, "depth_scale": 1000,
            "frames": frames}  # fmt: skip
    (d / "scene.json").write_text(json.dumps(meta))


def _plane_frame(W: int, H: int, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """An image whose colour encodes the ray (R, G linear in x/z, y/z) and the depth of the plane
    0.1·x − 0.2·y + z = 2.5 (mm)."""
    v, u = np.meshgrid(np.arange(H, dtype=float), np.arange(W, dtype=float), indexing="ij")
    x, y = (u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1]
    z = 2.5 / (0.1 * x - 0.2 * y + 1.0)
    rgb = np.stack([128 + 180 * x, 128 + 180 * y, np.full_like(x, 90.0)], -1)
    return np.clip(rgb, 0, 255).round().astype(np.uint8), (z * 1000).round().astype(np.uint16)


def _plane_depth(K: np.ndarray, W: int, H: int) -> np.ndarray:
    v, u = np.meshgrid(np.arange(H, dtype=float), np.arange(W, dtype=float), indexing="ij")
    x, y = (u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1]
    return 2.5 / (0.1 * x - 0.2 * y + 1.0)


def _pairs(source_dir: Path, scene: str, ids: list[str], max_gap: int, rng) -> list[dict]:
    return [{"scene": scene, "frame0": a, "frame1": b, "covis_0in1": float(rng.uniform(0, 1)),
             "baseline_m": 0.1, "rot_deg": 5.0}
            for i, a in enumerate(ids) for b in ids[i + 1 : i + 1 + max_gap]]  # fmt: skip


def make_real_root(root: Path, images: bool = False, holo_frames: int = 125) -> Path:
    """A folder laid out like the full real-data sets (every source, also the excluded ScanNet ones)."""
    rng = np.random.default_rng(0)

    def source(name: str, scenes: dict[str, tuple[list[str], list[bool], list[bool]]], gap: int) -> None:
        W, H, K = SOURCES_GEOMETRY.get(name, (64, 48, K_TUM3))
        pairs = []
        for scene, (ids, dep, posed) in scenes.items():
            _write_scene(root / name / scene, name, ids, dep, posed, W, H, K, images)
            pairs += _pairs(root / name, scene, ids, gap, rng)
        (root / name / "pairs_index.json").write_text(json.dumps({"pairs": pairs}))

    n = holo_frames
    source("hololens_dvmvs", {"000": ([f"{3 * (i + 1):05d}" for i in range(n)], [True] * n, [True] * n)}, 5)
    tum = [f"13418479{i:02d}.5" for i in range(8)]
    tum_depth, tum_posed = [i % 2 == 0 for i in range(8)], [i > 0 for i in range(8)]
    source("tum_fr3_long_office", {"fr3": (tum, tum_depth, tum_posed)}, 7)
    demon = {f"pair_{i:05d}": (["0000", "0001"], [True] * 2, [True] * 2) for i in range(6)}
    source("demon_tum_rgbd", demon, 1)
    source("tum_fr1_pairs_lucassheng", {"case_1": (["prev", "curr"], [True] * 2, [True] * 2)}, 1)
    source("nyu_slambook_weakpose", {"ch5_rgbd": (["1", "2", "3"], [True] * 3, [True] * 3)}, 2)
    source("nyu_metric3d_singleview", {"nyu_demo": (["00000", "00001"], [True] * 2, [False] * 2)}, 0)
    source("scannet_deltas", {"scene0707_00": (["0", "1"], [True] * 2, [True] * 2)}, 1)
    return root
