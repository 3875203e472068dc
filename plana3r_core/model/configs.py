"""Typed model configurations and the registry of named models.

`plana3r-v1` / `plana3r-v2` reproduce the published architecture exactly (so that the released checkpoints
load strictly); `tiny` is the same code with small widths and depths, for CPU training and fast CPU inference.
Constructing a config never touches a GPU, the file system or logging.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field

PRECISIONS = ("fp32", "bf16", "int8")
"""Inference precisions of the network (plana3r_core.model.precision applies them; torch-free here so that
the service's settings can validate the choice without importing torch)."""


@dataclass(frozen=True)
class EncoderConfig:
    """The siamese CroCo ViT encoder."""

    embed_dim: int = 1024
    """token width"""
    depth: int = 24
    """number of transformer blocks"""
    num_heads: int = 16
    """attention heads (head width = embed_dim / num_heads; must be divisible by 4 for RoPE2D)"""


@dataclass(frozen=True)
class DecoderConfig:
    """The two cross-attention decoders (`dec_blocks`, `dec_blocks2`), updated synchronously."""

    embed_dim: int = 768
    """token width (the published code hard-codes 768)"""
    depth: int = 12
    """blocks per decoder"""
    num_heads: int = 12
    """attention heads"""


@dataclass(frozen=True)
class Plana3RConfig:
    """Everything that defines a Plana3R network and how images are prepared for it."""

    name: str
    """registry name"""
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    decoder: DecoderConfig = field(default_factory=DecoderConfig)
    patch_size: int = 16
    """ViT patch size (the low-resolution primitive grid has stride patch_size, the high one patch_size/2)"""
    mlp_ratio: float = 4.0
    """hidden width of the transformer MLPs, relative to the token width"""
    head_dim: int = 512
    """hidden width of every head MLP (plane, pose, FoV, point map)"""
    rope_base: float = 100.0
    """RoPE2D base frequency (`RoPE100`)"""
    norm_eps: float = 1e-6
    """LayerNorm epsilon"""
    long_side: int = 512
    """working resolution: images are resized so that their long side is this many pixels, then cropped to
    multiples of the patch size (512x384 for 4:3 photos)"""
    predicts_fov: bool = False
    """v2: a FoV head per view (so intrinsics are optional) and a DUSt3R-style point-map head"""
    depth_min: float = 0.2
    """primitive centre depths are clamped to [depth_min, depth_max] metres (except in warm-up training)"""
    depth_max: float = 10.0
    radius_min: float = 1e-3
    """primitive half-extents are clamped to at least this (metres)"""
    pts3d_clip: float = 100.0
    """v2 point map: coordinates are clipped to +-pts3d_clip (`depth_mode=('linear', -100, 100)`)"""
    canonical_focal: float | None = None
    """canonical-camera depth (Metric3D's canonical space; docs/model.md, "Canonical focal length"): the
    network sees no intrinsics, so its heads predict the scene as a camera of this focal length (network
    pixels) would see it, and the forward scales depths, half-extents and the translation by f / this, with
    f the geometric mean of both views' focal lengths.  None: the heads' output is metric as it is (the
    published checkpoints)"""

    def __post_init__(self) -> None:
        for part in (self.encoder, self.decoder):
            if part.embed_dim % part.num_heads:
                raise ValueError(
                    f"{self.name}: embed_dim {part.embed_dim} not divisible by {part.num_heads} heads"
                )
            if (part.embed_dim // part.num_heads) % 4:
                raise ValueError(f"{self.name}: head width must be a multiple of 4 for RoPE2D")
        if self.canonical_focal is not None and (self.predicts_fov or not self.canonical_focal > 0):
            raise ValueError(f"{self.name}: canonical_focal needs given intrinsics and a positive value")
        if self.patch_size % 2 or self.long_side % self.patch_size:
            raise ValueError(f"{self.name}: long_side must be a multiple of an even patch_size")

    @property
    def high_stride(self) -> int:
        """Stride of the upsampled (high-resolution) primitive grid."""
        return self.patch_size // 2


def config_to_json(config: Plana3RConfig) -> str:
    """The config as JSON, as weight files record it (safetensors metadata, training checkpoints)."""
    return json.dumps(dataclasses.asdict(config))


def config_from_json(text: str) -> Plana3RConfig:
    """Inverse of `config_to_json`; fields a file predates take their defaults."""
    d = json.loads(text)
    d["encoder"] = EncoderConfig(**d["encoder"])
    d["decoder"] = DecoderConfig(**d["decoder"])
    return Plana3RConfig(**d)


_REGISTRY: dict[str, Plana3RConfig] = {}


def register_config(config: Plana3RConfig) -> Plana3RConfig:
    if config.name in _REGISTRY:
        raise ValueError(f"model config {config.name!r} is already registered")
    _REGISTRY[config.name] = config
    return config


def get_config(name: str) -> Plana3RConfig:
    try:
        return _REGISTRY[name]
    except KeyError:
        raise ValueError(f"unknown model {name!r}; registered: {', '.join(sorted(_REGISTRY))}") from None


def list_models() -> list[str]:
    return sorted(_REGISTRY)


PLANA3R_V1 = register_config(Plana3RConfig(name="plana3r-v1"))
PLANA3R_V2 = register_config(Plana3RConfig(name="plana3r-v2", predicts_fov=True))
# ~5 M parameters; 12x16 tokens per view at 256x192 (4:3).  Trainable on CPU in hours.
TINY = register_config(
    Plana3RConfig(
        name="tiny",
        encoder=EncoderConfig(embed_dim=192, depth=6, num_heads=3),
        decoder=DecoderConfig(embed_dim=128, depth=4, num_heads=4),
        head_dim=128,
        long_side=256,
        canonical_focal=221.7,  # 60° horizontal field of view at 256 px: the training rooms' 45–75° middle
    )
)
