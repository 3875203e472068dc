"""Plana3R network, configs/registry and checkpoint loading.

build_model(name)                                  # random-initialised network of a registered config
load_checkpoint(path, name=None, map_location="cpu")  # published .pth or our safetensors, strict
load_model(name="tiny", checkpoint=None, device="cpu")  # what the service and CLI use
"""

from __future__ import annotations

from plana3r_core.model.checkpoint import (
    build_model,
    init_from_dust3r,
    load_checkpoint,
    load_model,
    save_safetensors,
)
from plana3r_core.model.configs import Plana3RConfig, get_config, list_models, register_config
from plana3r_core.model.plana3r import Plana3R

__all__ = [
    "Plana3R",
    "Plana3RConfig",
    "build_model",
    "get_config",
    "init_from_dust3r",
    "list_models",
    "load_checkpoint",
    "load_model",
    "register_config",
    "save_safetensors",
]
