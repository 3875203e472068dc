"""Building models and loading weights.

* Published checkpoints (`plana3r_v1_official.pth`, `plana3r_v2_official.pth`) are `torch.save` pickles
  holding `{"model": state_dict, "args": argparse.Namespace, ...}` or a bare state dict. They are read with
  `torch.load(weights_only=True)` and a short allow-list of harmless globals: no pickled code ever runs. The
  state dict is loaded strictly.
* Our own weights are safetensors files whose metadata records the config (`save_safetensors`).
* `init_from_dust3r` initialises the encoder/decoders from a DUSt3R (or CroCo) checkpoint, for training.
"""

from __future__ import annotations

import argparse
import logging
import pathlib
import pickle
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import torch
from torch import Tensor, nn

from plana3r_core.model.configs import (
    Plana3RConfig,
    config_from_json,
    config_to_json,
    get_config,
    list_models,
)
from plana3r_core.model.plana3r import Plana3R
from plana3r_core.model.precision import apply_precision, check_precision

logger = logging.getLogger(__name__)

TINY_WEIGHTS = Path(__file__).resolve().parents[1] / "weights" / "tiny.safetensors"
RANDOM_INIT_SEED = 0

# Globals the published training code pickles next to the weights (args, scalar metrics); nothing callable.
SAFE_GLOBALS: list = [
    argparse.Namespace,
    pathlib.PosixPath,
    pathlib.WindowsPath,
    np.dtype,
    np._core.multiarray.scalar,
    (np._core.multiarray.scalar, "numpy.core.multiarray.scalar"),  # as pickled by numpy 1.x
    *{type(np.dtype(t)) for t in ("float64", "float32", "int64", "int32", "bool")},
]


def build_model(name: str | Plana3RConfig) -> Plana3R:
    """A random-initialised network of a registered config (no files, no logging set-up, no GPU needed)."""
    cfg = name if isinstance(name, Plana3RConfig) else get_config(name)
    return Plana3R(cfg)


def _meta_shapes(cfg: Plana3RConfig) -> dict[str, tuple[int, ...]]:
    with torch.device("meta"):
        model = Plana3R(cfg)
    return {k: tuple(v.shape) for k, v in model.state_dict().items()}


def _safe_torch_load(path: Path, map_location: str | torch.device) -> object:
    try:
        with torch.serialization.safe_globals(SAFE_GLOBALS):
            return torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as exc:
        raise ValueError(
            f"{path}: refusing to unpickle a global that is not on the checkpoint allow-list "
            f"(only tensors and plain data are accepted): {str(exc).splitlines()[0]}"
        ) from exc
    except (RuntimeError, EOFError) as exc:
        raise ValueError(f"{path}: not a readable PyTorch checkpoint: {exc}") from exc


def _extract_state_dict(obj: object, path: Path) -> dict[str, Tensor]:
    if isinstance(obj, Mapping) and "model" in obj and isinstance(obj["model"], Mapping):
        obj = obj["model"]
    if not isinstance(obj, Mapping) or not obj or not all(isinstance(v, Tensor) for v in obj.values()):
        raise ValueError(f"{path}: expected a state dict (or a dict with a 'model' state dict) of tensors")
    state = dict(obj)
    if all(k.startswith("module.") for k in state):  # saved from DistributedDataParallel
        state = {k[len("module.") :]: v for k, v in state.items()}
    return state


def infer_config(state: Mapping[str, Tensor]) -> Plana3RConfig:
    """The registered config whose key -> shape table equals the state dict's."""
    shapes = {k: tuple(v.shape) for k, v in state.items()}
    has_fov = any(k.startswith("camera_head_fov.") for k in shapes)
    for name in list_models():
        cfg = get_config(name)
        if cfg.predicts_fov == has_fov and _meta_shapes(cfg) == shapes:
            return cfg
    raise ValueError(
        "the checkpoint matches no registered model config "
        f"({', '.join(list_models())}); pass name=... or check the file"
    )


def _describe_mismatch(cfg: Plana3RConfig, state: Mapping[str, Tensor]) -> str:
    want = _meta_shapes(cfg)
    missing = sorted(set(want) - set(state))
    unexpected = sorted(set(state) - set(want))
    wrong = sorted(k for k in set(want) & set(state) if tuple(state[k].shape) != want[k])
    parts = []
    for label, keys in (("missing", missing), ("unexpected", unexpected), ("wrong shape", wrong)):
        if keys:
            parts.append(f"{len(keys)} {label} (e.g. {', '.join(keys[:3])})")
    return "; ".join(parts)


_ALIGN = 64  # bytes: what torch's CPU allocator gives a fresh tensor


def _aligned(t: Tensor) -> Tensor:
    """`t`, or a copy of it in fresh memory when its data are not 64-byte aligned.  safetensors hands out
    views into one file buffer at arbitrary offsets; kept as parameters (assign=True) they take other SIMD
    code paths than freshly allocated ones, so a reloaded model would differ from the saved one in the last
    bit of its outputs."""
    return t if t.data_ptr() % _ALIGN == 0 else t.clone(memory_format=torch.contiguous_format)


def model_from_state_dict(state: Mapping[str, Tensor], cfg: Plana3RConfig) -> Plana3R:
    """Strictly load a state dict into a new model of `cfg` (built on the meta device: no wasted random
    init)."""
    problems = _describe_mismatch(cfg, state)
    if problems:
        raise ValueError(f"checkpoint does not match model {cfg.name!r}: {problems}")
    state = {k: _aligned(v.float() if v.is_floating_point() else v) for k, v in state.items()}
    with torch.device("meta"):
        model = Plana3R(cfg)
    model.load_state_dict(state, strict=True, assign=True)
    return model


def load_checkpoint(
    path: str | Path, name: str | None = None, map_location: str | torch.device = "cpu"
) -> nn.Module:
    """Load a published `.pth` or one of our `.safetensors` files strictly; returns the model in eval mode.

    name: registered config to load into (a safetensors file that records a config of that name is loaded
    with its own); None infers it (safetensors metadata, else key -> shape matching).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint file not found: {path}")
    cfg: Plana3RConfig | None = get_config(name) if name is not None else None
    if path.suffix == ".safetensors":
        from safetensors import safe_open
        from safetensors.torch import load_file

        with safe_open(str(path), framework="pt") as f:
            meta = f.metadata() or {}
        state = load_file(str(path), device=str(map_location))
        recorded = meta.get("config")
    else:
        obj = _safe_torch_load(path, map_location)
        state = _extract_state_dict(obj, path)
        recorded = obj.get("model_config") if isinstance(obj, Mapping) else None  # training checkpoints
    if isinstance(recorded, str):
        stored = config_from_json(recorded)
        if cfg is None or stored.name == cfg.name:
            # the file records how its weights were trained (an edited config under a registered name, or
            # one from before a field existed, e.g. canonical_focal): trust the file
            cfg = stored
    if cfg is None:
        cfg = infer_config(state)
    model = model_from_state_dict(state, cfg)
    logger.info("loaded %s weights from %s", cfg.name, path)
    return model.eval()


def save_safetensors(model: Plana3R, path: str | Path) -> Path:
    """Write the model's weights (and its config, as metadata) to a safetensors file."""
    from safetensors.torch import save_file

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().contiguous().cpu() for k, v in model.state_dict().items()}
    meta = {
        "format": "plana3r",
        "model": model.config.name,
        "config": config_to_json(model.config),
    }
    save_file(state, str(path), metadata=meta)
    return path


def average_weights(models: list[Plana3R]) -> Plana3R:
    """A new model whose every tensor is the uniform mean of the models' (one config for all; a "model
    soup" of a run's last checkpoints, `scripts/average_checkpoints.py`)."""
    if not models:
        raise ValueError("average_weights needs at least one model")
    config = models[0].config
    for m in models[1:]:
        if m.config != config:
            raise ValueError(f"cannot average {m.config.name!r} weights of another config")
    states = [m.state_dict() for m in models]
    mean = {k: (sum(s[k].double() for s in states) / len(states)).to(v.dtype) for k, v in states[0].items()}
    return model_from_state_dict(mean, config).eval()


def load_model(
    name: str = "tiny",
    checkpoint: str | Path | None = None,
    device: str | torch.device = "cpu",
    *,
    precision: str = "fp32",
) -> nn.Module:
    """The model the service and CLI run, in eval mode on `device`.

    With a checkpoint: that file (strict). `tiny` without one: the shipped weights
    (`plana3r_core/weights/tiny.safetensors`) when present, else a deterministic random initialisation (seed
    0; logged as a warning: the results are meaningless). `plana3r-v1` / `plana3r-v2` need a checkpoint.
    precision: "fp32", "bf16" or "int8" (`plana3r_core.model.precision`: bf16 autocast of the
    encoder/decoders, fast with AMX; int8 dynamic quantization of their linear layers, CPU only).
    """
    cfg = get_config(name)
    check_precision(precision)
    if checkpoint is not None:
        model = load_checkpoint(checkpoint, name=name)
    elif name == "tiny" and TINY_WEIGHTS.is_file():
        model = load_checkpoint(TINY_WEIGHTS, name=name)
    elif name == "tiny":
        logger.warning(
            "no trained weights at %s: using a randomly initialised (UNTRAINED) tiny model, seed %d",
            TINY_WEIGHTS,
            RANDOM_INIT_SEED,
        )
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(RANDOM_INIT_SEED)
            model = Plana3R(cfg)
    else:
        raise ValueError(
            f"model {name!r} needs a checkpoint file (e.g. plana3r_v1_official.pth); none was given"
        )
    return apply_precision(model.to(device).eval(), precision)


# --------------------------------------------------------------------------------------------- DUSt3R init
_BACKBONE_PREFIXES = (
    "patch_embed.",
    "enc_blocks.",
    "enc_norm.",
    "decoder_embed.",
    "dec_blocks.",
    "dec_blocks2.",
    "dec_norm.",
)


def init_from_dust3r(model: Plana3R, path: str | Path, map_location: str | torch.device = "cpu") -> list[str]:
    """Copy the encoder/decoder weights of a DUSt3R (or CroCo) checkpoint into `model.encoder`.

    DUSt3R keys have no `encoder.` prefix; the DPT/linear heads are skipped when their shapes differ; old
    checkpoints without `dec_blocks2` get a copy of `dec_blocks` (as DUSt3R's own loader does). Every backbone
    parameter (patch embedding, encoder, decoders, norms) must be found with the right shape, else ValueError.
    Returns the loaded parameter names (with the `encoder.` prefix).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"DUSt3R checkpoint not found: {path}")
    if path.suffix == ".safetensors":
        from safetensors.torch import load_file

        src = load_file(str(path), device=str(map_location))
    else:
        src = _extract_state_dict(_safe_torch_load(path, map_location), path)
    src = {k.removeprefix("encoder."): v for k, v in src.items()}
    if not any(k.startswith("dec_blocks2.") for k in src):
        src.update(
            {
                "dec_blocks2." + k[len("dec_blocks.") :]: v
                for k, v in src.items()
                if k.startswith("dec_blocks.")
            }
        )
    target = model.encoder.state_dict()
    loaded, skipped = {}, []
    for k, v in src.items():
        if k in target and tuple(target[k].shape) == tuple(v.shape):
            loaded[k] = v.to(target[k].dtype)
        else:
            skipped.append(k)
    missing = sorted(k for k in target if k.startswith(_BACKBONE_PREFIXES) and k not in loaded)
    if missing:
        raise ValueError(
            f"{path}: {len(missing)} backbone parameters missing or of the wrong shape for "
            f"{model.config.name!r} "
            f"(e.g. {', '.join(missing[:3])})"
        )
    model.encoder.load_state_dict(loaded, strict=False)
    logger.info("initialised %d backbone tensors from %s (%d skipped)", len(loaded), path, len(skipped))
    return ["encoder." + k for k in loaded]
