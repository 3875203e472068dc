"""Training and evaluation data: the synthetic indoor-pair generator and readers for real RGB-D captures.

generate_pair(seed)                  # synthetic pair with exact GT (synthetic.py)
SyntheticPairs(length, seed_base)    # map-style dataset of generated pairs
load_scene(dir), read_pairs_index(source_dir), RealPairs(refs)   # real data (real.py)

Layers, each importing only the ones before it (tests/test_import_cycles.py):

1. formats and decoding: prepare.py (network-size resize/crop, depth-map helpers), planefit.py;
2. real scenes and splits: real.py (readers, pairs), split.py (train/eval split), realpack.py (the packed
   training split and its JPEG frames);
3. synthetic scenes: scene.py (rooms of rectangles, the clutter type), clutter.py, cameras.py, raycast.py,
   phototex.py (textures from real photos: layer 2), shading.py, synthetic.py (the pair generator).
"""

from __future__ import annotations

from plana3r_core.data.prepare import NetworkSize, overlap_fraction, resize_crop, scale_crop_intrinsics
from plana3r_core.data.real import (
    DataFormatError,
    PairRef,
    RealPairs,
    RealScene,
    compute_pairs,
    load_scannet_folder,
    load_scene,
    load_scene_json,
    read_pairs_index,
    sample_by_overlap,
)
from plana3r_core.data.synthetic import (
    HELDOUT_SEED_BASE,
    TRAIN_SEED_LIMIT,
    SyntheticConfig,
    SyntheticPairs,
    generate_pair,
)

__all__ = [
    "HELDOUT_SEED_BASE",
    "TRAIN_SEED_LIMIT",
    "DataFormatError",
    "NetworkSize",
    "PairRef",
    "RealPairs",
    "RealScene",
    "SyntheticConfig",
    "SyntheticPairs",
    "compute_pairs",
    "generate_pair",
    "load_scannet_folder",
    "load_scene",
    "load_scene_json",
    "overlap_fraction",
    "read_pairs_index",
    "resize_crop",
    "sample_by_overlap",
    "scale_crop_intrinsics",
]
