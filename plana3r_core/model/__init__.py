"""Plana3R network, configs/registry and checkpoint loading.

build_model(name)                                  # random-initialised network of a registered config
load_checkpoint(path, name=None, map_location="cpu")  # published .pth or our safetensors, strict
load_model(name="tiny", checkpoint=None, device="cpu", precision="fp32")  # what the service and CLI use
apply_precision(model, "fp32" | "bf16" | "int8")  # plana3r_core.model.precision
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

# Lazy (PEP 562): `plana3r_core.model.configs` (the model registry, torch-free) is read by the API process,
# which has no torch; importing the package must not pull in the network code.
_EXPORTS = {
    "average_weights": "checkpoint",
    "build_model": "checkpoint",
    "init_from_dust3r": "checkpoint",
    "load_checkpoint": "checkpoint",
    "load_model": "checkpoint",
    "save_safetensors": "checkpoint",
    "Plana3RConfig": "configs",
    "get_config": "configs",
    "list_models": "configs",
    "register_config": "configs",
    "Plana3R": "plana3r",
    "PRECISIONS": "precision",
    "apply_precision": "precision",
}

if TYPE_CHECKING:
    from plana3r_core.model.checkpoint import (
        average_weights,
        build_model,
        init_from_dust3r,
        load_checkpoint,
        load_model,
        save_safetensors,
    )
    from plana3r_core.model.configs import Plana3RConfig, get_config, list_models, register_config
    from plana3r_core.model.plana3r import Plana3R
    from plana3r_core.model.precision import PRECISIONS, apply_precision


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value


__all__ = [
    "PRECISIONS",
    "Plana3R",
    "Plana3RConfig",
    "apply_precision",
    "average_weights",
    "build_model",
    "get_config",
    "init_from_dust3r",
    "list_models",
    "load_checkpoint",
    "load_model",
    "register_config",
    "save_safetensors",
]
