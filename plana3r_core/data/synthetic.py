"""Synthetic two-view indoor pairs with exact ground truth, deterministic by seed.

`generate_pair(seed)` builds a room (scene.py), a capture pair (cameras.py), ray casts both views
(raycast.py) and shades them (shading.py).  Everything is a function of the seed only.

Seed ranges: training draws seeds in [0, TRAIN_SEED_LIMIT); held-out evaluation uses seeds from
HELDOUT_SEED_BASE upwards, which training never touches.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass, field

import numpy as np
import torch
from torch.utils.data import Dataset

from plana3r_core.data.cameras import (
    CameraConfig,
    close_up_camera,
    intrinsics,
    sample_close,
    sample_first,
    sample_second,
)
from plana3r_core.data.clutter import add_clutter, add_tabletop
from plana3r_core.data.phototex import PhotoBank, assign_photo_textures, photo_bank
from plana3r_core.data.prepare import overlap_fraction
from plana3r_core.data.raycast import raycast
from plana3r_core.data.scene import SceneConfig, generate_scene
from plana3r_core.data.shading import albedo, photograph, shading

log = logging.getLogger(__name__)

TRAIN_SEED_LIMIT = 1_000_000_000
HELDOUT_SEED_BASE = 2_000_000_000


@dataclass(frozen=True)
class SyntheticConfig:
    scene: SceneConfig = field(default_factory=SceneConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    min_depth: float = 0.3  # views with more than max_near_fraction of pixels closer than this are redrawn
    max_near_fraction: float = 0.1
    max_depth: float = 10.0
    # real-photo textures (phototex.py): a packed real training split to cut them from, and the fraction of
    # a room's materials that get one (0 or no path: procedural textures only, the rooms of before)
    photo_textures: str | None = None
    photo_fraction: float = 0.5
    # print each photo at its real width (phototex.py, "Metric size") instead of across the rectangle
    photo_metric: bool = False
    # non-planar clutter (clutter.py): objects per room, drawn uniformly in this range ((0, 0): none)
    clutter_count: tuple[int, int] = (0, 0)
    # small objects on the furniture tops (clutter.add_tabletop), for close-ups ((0, 0): none)
    tabletop_count: tuple[int, int] = (0, 0)
    # a factor on every metric length of the procedural textures (1: the sizes of before); the probe
    # `scripts/research/scene_scale.py --texture-scale F` asks whether the network reads distance off them
    texture_scale: float = 1.0


def real_statistics_config(width: int = 256, height: int = 192) -> SyntheticConfig:
    """Training rooms and cameras moved towards the statistics of the real training split (issue 17; the
    held-out synthetic evaluation keeps `SyntheticConfig()`, so its numbers stay comparable):

    * horizontal field of view 45–75° (default 55–75°): the real training frames at the network size have
      52° (hololens_dvmvs, fx 264 px), 62° (tum_fr3_long_office, 214 px) and 63° (NYU, 207 px), and the zoom
      crops of the packed real split narrow them to 42°;
    * ceiling height 2.4–3.0 m (default 2.4–3.2 m) and hand-held camera height 1.0–1.7 m (default 1.0–1.8 m),
      the ranges the issue gives for offices and homes (the real split has no gravity direction to fit them).
    """
    cam = dataclasses.replace(CameraConfig(), width=width, height=height, hfov_deg=(45.0, 75.0),
                              eye_height=(1.0, 1.7))  # fmt: skip
    return SyntheticConfig(scene=dataclasses.replace(SceneConfig(), room_height=(2.4, 3.0)), camera=cam)


def render_view(
    scene,
    K: np.ndarray,
    T_world_from_cam: np.ndarray,
    H: int,
    W: int,
    rng: np.random.Generator,
    photos: PhotoBank | None = None,
) -> dict[str, torch.Tensor]:
    hits = raycast(scene, K, T_world_from_cam, H, W)
    lin = albedo(scene, hits, photos) * shading(scene, hits, T_world_from_cam)[..., None]
    rgb = photograph(lin, rng)
    plane_ids = torch.as_tensor(scene.surface_plane_id())
    plane = torch.where(hits.rect >= 0, plane_ids[hits.rect.clamp_min(0)], 0)
    return {
        "rgb": rgb,  # [3, H, W] float32 in [0, 1]
        "depth": hits.depth,  # [H, W] metres
        "normal": hits.normal_cam.permute(2, 0, 1).contiguous(),  # [3, H, W]
        "plane_id": plane,  # [H, W] int64, 0 = none
    }


def generate_pair(seed: int, cfg: SyntheticConfig | None = None) -> dict[str, torch.Tensor]:
    """One pair.  Keys (view axis first): rgb [2,3,H,W], depth [2,H,W], normal [2,3,H,W], plane_id [2,H,W],
    K [2,3,3], T_world_from_cam [2,4,4], T_1_from_2 [4,4] (camera 2 → camera 1), overlap [], has_depth [2],
    seed []."""
    cfg = cfg or SyntheticConfig()
    rng = np.random.Generator(np.random.PCG64(int(seed)))
    photos = photo_bank(cfg.photo_textures) if cfg.photo_textures and cfg.photo_fraction > 0 else None
    photo_rng = np.random.default_rng([int(seed), 0x9407])  # its own stream: rooms without photos unchanged
    clutter_rng = np.random.default_rng([int(seed), 0xC1077E])  # the same for clutter
    H, W = cfg.camera.height, cfg.camera.width
    for _attempt in range(20):
        scene = generate_scene(rng, cfg.scene)
        if photos is not None:
            metres = photos.metres if cfg.photo_metric else None
            scene = assign_photo_textures(scene, len(photos), photo_rng, cfg.photo_fraction, metres)
        if cfg.clutter_count[1] > 0:
            scene = add_clutter(scene, clutter_rng, cfg.clutter_count)
        if cfg.tabletop_count[1] > 0:
            scene = add_tabletop(scene, clutter_rng, cfg.tabletop_count)
        if cfg.texture_scale != 1.0:
            scene = dataclasses.replace(scene, texture_scale=cfg.texture_scale)
        views = []
        poses = []
        Ks = []
        close = cfg.camera.close_prob > 0 and rng.random() < cfg.camera.close_prob  # no draw when off
        T1 = sample_close(scene, rng, cfg.camera) if close else sample_first(scene, rng, cfg.camera)
        if T1 is None:
            continue
        K1 = intrinsics(rng, cfg.camera)
        v1 = render_view(scene, K1, T1, H, W, rng, photos)
        if not _usable(v1["depth"], cfg) or not _varied(v1["plane_id"]):
            continue
        centre = v1["depth"][H // 2, W // 2].item()
        ray = np.linalg.inv(K1) @ np.array([(W - 1) / 2, (H - 1) / 2, 1.0])
        fixation = T1[:3, :3] @ (ray * centre) + T1[:3, 3]
        T2 = sample_second(scene, T1, fixation, rng, close_up_camera(cfg.camera) if close else cfg.camera)
        if T2 is None:
            continue
        K2 = intrinsics(rng, cfg.camera) if rng.random() < 0.3 else K1.copy()
        v2 = render_view(scene, K2, T2, H, W, rng, photos)
        if not _usable(v2["depth"], cfg) or not _varied(v2["plane_id"]):
            continue
        views, poses, Ks = [v1, v2], [T1, T2], [K1, K2]
        break
    else:
        raise RuntimeError(f"synthetic generator found no usable pair for seed {seed}")
    T = torch.as_tensor(np.stack(poses), dtype=torch.float64)
    T_1_from_2 = torch.linalg.inv(T[0]) @ T[1]
    K = torch.as_tensor(np.stack(Ks), dtype=torch.float32)
    out = {k: torch.stack([v[k] for v in views]) for k in views[0]}
    out["K"] = K
    out["T_world_from_cam"] = T.float()
    out["T_1_from_2"] = T_1_from_2.float()
    out["overlap"] = torch.tensor(
        overlap_fraction(out["depth"][0], K[0], out["depth"][1], K[1], torch.linalg.inv(T_1_from_2).float())
    )
    out["has_depth"] = torch.tensor([True, True])
    out["seed"] = torch.tensor(int(seed))
    return out


def _usable(depth: torch.Tensor, cfg: SyntheticConfig) -> bool:
    valid = depth > 0
    if valid.float().mean() < 0.999:
        return False
    near = (depth < cfg.min_depth).float().mean().item()
    far = (depth > cfg.max_depth).float().mean().item()
    return near <= cfg.max_near_fraction and far <= 0.02


def _varied(plane_id: torch.Tensor, max_fraction: float = 0.75) -> bool:
    """False for views filled by one plane (a blank wall up close: nothing to learn or match)."""
    counts = torch.bincount(plane_id.reshape(-1))
    return float(counts.max()) <= max_fraction * plane_id.numel()


class SyntheticPairs(Dataset):
    """Map-style dataset: item i is `generate_pair(seed_base + i)`."""

    def __init__(self, length: int, seed_base: int = 0, cfg: SyntheticConfig | None = None) -> None:
        if seed_base < 0 or length <= 0:
            raise ValueError("SyntheticPairs needs length > 0 and seed_base >= 0")
        self.length = length
        self.seed_base = seed_base
        self.cfg = cfg or SyntheticConfig()

    def __len__(self) -> int:
        return self.length

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        if not 0 <= i < self.length:
            raise IndexError(i)
        return generate_pair(self.seed_base + i, self.cfg)
