"""Plana3R network, configs/registry and checkpoint loading.

build_model(name)                                  # random-initialised network of a registered config
load_checkpoint(path, name=None, map_location="cpu")  # published .pth or our safetensors, strict
load_model(name="tiny", checkpoint=None, device="cpu", precision="fp32")  # what the service and CLI use
apply_precision(model, "fp32" | "bf16" | "int8")  # plana3r_core.model.precision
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
from plana3r_core.model.precision import PRECISIONS, apply_precision

__all__ = [
    "PRECISIONS",
    "Plana3R",
    "Plana3RConfig",
    "apply_precision",
    "build_model",
    "get_config",
    "init_from_dust3r",
    "list_models",
    "load_checkpoint",
    "load_model",
    "register_config",
    "save_safetensors",
]
