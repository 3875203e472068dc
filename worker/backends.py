"""What a worker runs a job with. `PLANA3R_PIPELINE` names the backend: `real` (the default), `simulated`,
or any class as `module:Class`.

- `RealBackend` (the default): the native extension (`plana3r_ext.loader.load`) and the model
  (`plana3r_core.model.load_model`) are loaded once at start-up; jobs run `plana3r_core.pipeline.reconstruct`
  and `plana3r_core.export.write_artifacts`.
- `SimulatedBackend`: no model, a fixed scene and configurable stage delays/faults. Used by the service's
  load tests and `plana3r bench service` to measure the service's own overhead, and by fault-injection tests
  (a worker to SIGKILL mid-stage). It is never the default and reports itself as `simulated` in /readyz data.
"""

from __future__ import annotations

import dataclasses
import importlib
import json
import logging
import os
import struct
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol, get_args

import numpy as np

from jobs.manifest import ARTIFACT_FILES, PIPELINE_STAGES, VIEW_NAMES
from plana3r_core.options import Output, ReconstructOptions

logger = logging.getLogger(__name__)

Progress = Callable[..., None]


class Backend(Protocol):
    name: str

    def start(
        self, model: str, checkpoint: Path | None, device: str, precision: str = "fp32"
    ) -> dict[str, Any]:
        """Load everything a job needs; raise if anything is missing. Returns facts for the heartbeat."""

    def reconstruct(
        self,
        images: list[np.ndarray],
        intrinsics: list[np.ndarray | None] | None,
        options: ReconstructOptions,
        progress: Progress,
        intrinsics_source: list[str] | None = None,
    ) -> Any:
        """K per view in pixels of the upright image (None: the FoV model's), and where each came from."""

    def write_artifacts(self, recon: Any, out_dir: Path, options: ReconstructOptions) -> None: ...


def load_backend(spec: str) -> Backend:
    named = {"real": RealBackend, "simulated": SimulatedBackend}
    if spec in named:
        return named[spec]()
    module_name, _, cls_name = spec.partition(":")
    if not cls_name:
        raise ValueError(f"PLANA3R_PIPELINE must be real, simulated or 'module:Class', got {spec!r}")
    cls = getattr(importlib.import_module(module_name), cls_name)
    return cls()


def resolve_device(device: str) -> str:
    if device != "auto":
        return device
    import torch

    return "cuda" if torch.cuda.is_available() else "cpu"


class RealBackend:
    name = "real"

    def __init__(self) -> None:
        self.model: Any = None
        self.device = "cpu"

    def start(
        self, model: str, checkpoint: Path | None, device: str, precision: str = "fp32"
    ) -> dict[str, Any]:
        from plana3r_ext.loader import load as load_ext

        from plana3r_core.model import load_model

        self.device = resolve_device(device)
        t0 = time.perf_counter()
        ext = load_ext()  # builds (or loads the cached build of) the native op; raises if it cannot
        check = check_render(self.device)  # the op runs on this worker's device and agrees with the reference
        t1 = time.perf_counter()
        self.model = load_model(model, checkpoint, self.device, precision=precision)
        self.warm_up()
        t2 = time.perf_counter()
        logger.info(
            "extension ready in %.1f s, model %s on %s in %.1f s", t1 - t0, model, self.device, t2 - t1
        )
        logger.info("render self-check on %s: %s", self.device, check)
        return {
            "ext_loaded": True,  # load_ext() and the self-check above raise otherwise
            "ext": _describe(ext),
            "device": self.device,
            "precision": precision,
            "load_s": round(t2 - t0, 2),
            "render_check": check,
        }

    def warm_up(self) -> None:
        """One small job before the first real one: every lazily imported module (scipy, the planes and
        export code) and thread pool is set up now, outside any job's memory limit, and fails loudly here."""
        import tempfile

        rng = np.random.default_rng(0)
        images = [(rng.random((96, 128, 3)) * 255).astype(np.uint8) for _ in range(2)]
        K = np.array([[100.0, 0.0, 63.5], [0.0, 100.0, 47.5], [0.0, 0.0, 1.0]])
        # every output, so that the exports' libraries (pycolmap, usd-core) are loaded here, not in a job
        options = ReconstructOptions(model=self.model.config.name, outputs=list(get_args(Output)))
        recon = self.reconstruct(images, [K, K], options, lambda *a, **k: None)
        with tempfile.TemporaryDirectory(prefix="plana3r-warm-up-") as d:
            self.write_artifacts(recon, Path(d), options)

    def reconstruct(self, images, intrinsics, options, progress, intrinsics_source=None):
        from plana3r_core.pipeline import reconstruct

        # the worker bounded the images (and K) to PLANA3R_MAX_OUTPUT_SIDE when it loaded them
        return reconstruct(images, intrinsics, self.model, options, progress=progress, max_output_side=None,
                           intrinsics_source=intrinsics_source)  # fmt: skip

    def write_artifacts(self, recon, out_dir, options):
        from plana3r_core.export import write_artifacts

        write_artifacts(recon, out_dir, options)


def check_render(device: str) -> str:
    """The kernel package's self-check (`plana3r_ext.selfcheck`) on `device`.

    Raises RuntimeError when compiled and reference disagree (e.g. a CUDA build without kernels for this
    GPU)."""
    from plana3r_ext.selfcheck import self_check

    result = self_check(device)
    if not result.ok:
        raise RuntimeError(f"compiled renderer {result.message()}")
    return f"ok ({result.message()})"


def _describe(ext: Any) -> str:
    """A short JSON description of the loaded extension (BuildInfo or anything else) for the heartbeat."""
    if dataclasses.is_dataclass(ext) and not isinstance(ext, type):
        keep = ("name", "with_cuda", "source_hash")
        fields = {k: v for k, v in dataclasses.asdict(ext).items() if k in keep}
        return json.dumps(fields, default=str, sort_keys=True)
    if isinstance(ext, dict):
        return json.dumps(ext, default=str, sort_keys=True)
    return getattr(ext, "__name__", None) or type(ext).__name__


class SimulatedBackend:
    """A stand-in pipeline with the real call shape. Env knobs:
    PLANA3R_SIM_STAGE_S    seconds spent in each stage (default 0)
    PLANA3R_SIM_FAIL_STAGE raise a RuntimeError in this stage
    """

    name = "simulated"

    def start(
        self, model: str, checkpoint: Path | None, device: str, precision: str = "fp32"
    ) -> dict[str, Any]:
        self.stage_s = float(os.environ.get("PLANA3R_SIM_STAGE_S", "0") or 0)
        self.fail_stage = os.environ.get("PLANA3R_SIM_FAIL_STAGE", "")
        # no extension is loaded; /readyz counts a simulated worker only when the deployment says
        # PLANA3R_PIPELINE=simulated (load tests), and shows its backend either way
        return {
            "ext_loaded": False,
            "ext": "simulated",
            "device": "cpu",
            "precision": precision,
            "load_s": 0.0,
        }

    def reconstruct(self, images, intrinsics, options, progress, intrinsics_source=None):
        for stage in PIPELINE_STAGES:
            progress(stage, 0.0)
            if self.stage_s:
                time.sleep(self.stage_s)
            if stage == self.fail_stage:
                raise RuntimeError(f"simulated failure in {stage}")
        sources = intrinsics_source or [
            "given" if K is not None else "network" for K in intrinsics or [None] * len(images)
        ]
        return {"images": images, "intrinsics": intrinsics, "model": options.model, "sources": sources}

    def write_artifacts(self, recon, out_dir, options):
        from PIL import Image

        views = []
        for k, img in enumerate(recon["images"]):
            h, w = img.shape[:2]
            K = recon["intrinsics"][k] if recon["intrinsics"] is not None else None
            K = None if K is None else K.tolist()
            views.append(
                {
                    "index": k,
                    "width": w,
                    "height": h,
                    "K": K,
                    "intrinsics_source": (recon.get("sources") or ["given"] * len(recon["images"]))[k],
                    "T_1_from_k": np.eye(4).tolist(),
                    "quaternion_wxyz": [1.0, 0.0, 0.0, 0.0],
                    "translation_m": [0.0, 0.0, 0.0],
                    "num_primitives": 0,
                }
            )
            vdir = out_dir / "views" / str(k)
            vdir.mkdir(parents=True)
            small = (max(1, w // 8), max(1, h // 8))
            for name in VIEW_NAMES:
                mode = "I;16" if name in ("labels", "depth") else "RGB"
                Image.new(mode, small).save(vdir / f"{name}.png")
        summary = {
            "model": recon["model"],
            "simulated": True,
            "views": views,
            "planes": [],
            "counts": {"views": len(views), "planes": 0, "primitives": 0},
            "timings_ms": {},
        }
        contents = {
            "result.json": json.dumps(summary).encode(),
            "scene.glb": _empty_glb(),
            "primitives.ply": _EMPTY_PLY,
        }
        for name in ARTIFACT_FILES:  # the manifest's whole-job files (scene_textured.glb is optional)
            if name in contents:
                (out_dir / name).write_bytes(contents[name])


_EMPTY_PLY = (
    b"ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\n"
    b"property float z\nelement face 0\nproperty list uchar int vertex_indices\nend_header\n"
)


def _empty_glb() -> bytes:
    doc = json.dumps(
        {
            "asset": {"version": "2.0", "generator": "plana3r simulated backend"},
            "scene": 0,
            "scenes": [{"nodes": []}],
        }
    ).encode()
    doc += b" " * (-len(doc) % 4)
    total = 12 + 8 + len(doc)
    return struct.pack("<4sII", b"glTF", 2, total) + struct.pack("<I4s", len(doc), b"JSON") + doc
