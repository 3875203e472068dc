"""Training loop: AdamW, linear warm-up + half-cycle cosine LR, gradient clipping, AMP where the device
supports it, checkpoints with exact resume, JSON-lines metrics, DDP through torchrun.

Data are a pure function of the step: step s of rank r uses the synthetic seeds
`seed_offset + (s·world + r)·pairs_per_rank + k`, so a resumed run sees exactly the batches it would have
seen, and two runs with the same config are bit-identical on the same machine and thread count.

Published schedule details kept: the first `no_render_epochs` epochs are a warm-up without rasterization and
without the depth clamp; batches are symmetrised (every pair also appears with its views swapped); AdamW betas
(0.9, 0.95), weight decay 0.05 except on biases and 1-D parameters.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import signal
import threading
import time
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import torch
import torch.distributed as dist
from torch import Tensor, nn

from plana3r_core.data.synthetic import HELDOUT_SEED_BASE, TRAIN_SEED_LIMIT, SyntheticConfig, generate_pair
from plana3r_core.geometry import intrinsics_to_fov, invert_pose
from plana3r_core.model.configs import config_from_json, config_to_json
from plana3r_core.train.losses import LossWeights
from plana3r_core.train.objective import RenderLossConfig, compute_objective

log = logging.getLogger(__name__)

VAL_SEED_BASE = (
    HELDOUT_SEED_BASE + 1_000_000
)  # validation pairs: held out from training and from `plana3r eval`


@dataclass
class TrainConfig:
    out_dir: str
    model: str = "tiny"
    steps: int = 20000  # scheduler horizon (total optimiser steps)
    batch_size: int = 4  # samples per rank and step (with symmetrize: batch_size/2 pairs in both orders)
    symmetrize: bool = True
    lr: float = 3e-4
    min_lr: float = 1e-6
    warmup_steps: int = 500
    weight_decay: float = 0.05
    betas: tuple[float, float] = (0.9, 0.95)
    grad_clip: float = 1.0
    amp: str = "auto"  # auto (bf16/fp16 on CUDA, off on CPU) | off | bf16 | fp16
    epoch_steps: int = 1000  # steps per "epoch" (the data are generated on the fly)
    no_render_epochs: int = 1  # warm-up epochs without rasterization
    render_every: int = 1  # render losses every n steps after the warm-up
    render_max_samples: int | None = None  # render only the first n samples of a batch
    render_backend: str | None = None  # None = compiled renderer, "reference" = pure PyTorch
    ckpt_every: int = 200
    keep_every: int = 0  # also keep checkpoint-{step}.pt every n steps (0 = never)
    log_every: int = 10
    val_every: int = 200
    val_pairs: int = 16
    seed: int = 0
    seed_offset: int = 0
    threads: int | None = None
    device: str = "auto"
    export_weights: str | None = None  # also write the latest weights here (safetensors) at each checkpoint
    init_dust3r: str | None = None
    init_weights: str | None = None  # start from these model weights (safetensors/.pth; fresh optimizer)
    stop_at: str | None = None  # ISO time (UTC): checkpoint and stop cleanly at that time
    max_steps_this_run: int | None = None  # stop (after a checkpoint) after this many steps of this process
    workers: int = 0  # data-generating worker processes (0 = generate in the training process)
    real_data: str | None = None  # packed real training split (.npz, plana3r_core.data.realpack)
    real_pairs: int = 1  # of the batch_size/2 pairs per rank and step, this many come from real_data
    real_metric: bool = True  # False: real samples supervise depth and motion up to scale only
    data: SyntheticConfig = field(default_factory=SyntheticConfig)
    weights: LossWeights = field(default_factory=LossWeights)

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self), sort_keys=True)


def lr_at(step: int, cfg: TrainConfig) -> float:
    """Linear warm-up to cfg.lr, then half-cycle cosine to cfg.min_lr at cfg.steps."""
    if step < cfg.warmup_steps:
        return cfg.lr * (step + 1) / cfg.warmup_steps
    span = max(cfg.steps - cfg.warmup_steps, 1)
    p = min((step - cfg.warmup_steps) / span, 1.0)
    return cfg.min_lr + (cfg.lr - cfg.min_lr) * 0.5 * (1 + math.cos(math.pi * p))


def _collate(samples: list[dict[str, Tensor]]) -> dict[str, Tensor]:
    return {k: torch.stack([s[k] for s in samples]) for k in samples[0]}


def swap_views(batch: dict[str, Tensor]) -> dict[str, Tensor]:
    """The same pairs with views 1 and 2 exchanged (the pose inverted)."""
    out = {}
    for k, v in batch.items():
        if k == "T_1_from_2":
            out[k] = invert_pose(v.double()).to(v.dtype)
        elif v.dim() >= 2 and v.shape[1] == 2 and k != "seed":
            out[k] = v.flip(1)
        else:
            out[k] = v
    return out


_REAL: dict[tuple[str, int, int], object] = {}


def real_source(cfg: TrainConfig):
    """The packed real split of cfg (loaded once per process), or None."""
    if not cfg.real_data or cfg.real_pairs <= 0:
        return None
    from plana3r_core.data.realpack import PackedReal

    key = (cfg.real_data, cfg.data.camera.width, cfg.data.camera.height)
    if key not in _REAL:
        _REAL[key] = PackedReal(cfg.real_data, cfg.data.camera.width, cfg.data.camera.height)
    return _REAL[key]


def synthetic_batch(step: int, cfg: TrainConfig, rank: int = 0, world: int = 1) -> dict[str, Tensor]:
    """The batch of one step and rank: synthetic pairs (seeds from the step), then cfg.real_pairs real
    samples (keys from the step) when cfg.real_data is set; symmetrised."""
    pairs = cfg.batch_size // 2 if cfg.symmetrize else cfg.batch_size
    base = cfg.seed_offset + (step * world + rank) * pairs
    real = real_source(cfg)
    n_real = min(cfg.real_pairs, pairs) if real is not None else 0
    samples = [generate_pair((base + k) % TRAIN_SEED_LIMIT, cfg.data) for k in range(pairs - n_real)]
    samples += [real.sample((cfg.seed_offset, step * world + rank, k)) for k in range(n_real)]
    batch = _collate(samples)
    if cfg.symmetrize:
        sw = swap_views(batch)
        batch = {k: torch.cat([batch[k], sw[k]]) for k in batch}
    return batch


class StepBatches(torch.utils.data.IterableDataset):
    """Batches of steps start, start+1, ... (worker w of n makes the steps ≡ w mod n; the DataLoader's
    round-robin over workers restores the order, so the stream is the same for any number of workers)."""

    def __init__(self, cfg: TrainConfig, start: int, rank: int, world: int) -> None:
        self.cfg, self.start, self.rank, self.world = cfg, start, rank, world

    def __iter__(self):
        info = torch.utils.data.get_worker_info()
        w, n = (info.id, info.num_workers) if info is not None else (0, 1)
        if info is not None:
            torch.set_num_threads(1)
            # a stop signal sent to the whole process group (`pkill -f`, `kill -- -PGID`, a container stop)
            # is the main process's to act on: it checkpoints and then shuts its workers down itself
            for sig in (signal.SIGTERM, signal.SIGINT):
                signal.signal(sig, signal.SIG_IGN)
        step = self.start + w
        while step < self.cfg.steps:
            yield synthetic_batch(step, self.cfg, self.rank, self.world)
            step += n


def _batches(cfg: TrainConfig, start: int, rank: int, world: int):
    if cfg.workers <= 0:
        return iter(StepBatches(cfg, start, rank, world))
    loader = torch.utils.data.DataLoader(
        StepBatches(cfg, start, rank, world), batch_size=None, num_workers=cfg.workers, prefetch_factor=4,
        persistent_workers=False,
    )  # fmt: skip
    return iter(loader)


def _resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


def _amp_dtype(cfg: TrainConfig, device: torch.device) -> torch.dtype | None:
    if cfg.amp == "off":
        return None
    if cfg.amp == "bf16":
        return torch.bfloat16
    if cfg.amp == "fp16":
        return torch.float16
    if cfg.amp != "auto":
        raise ValueError(f"amp must be auto, off, bf16 or fp16, got {cfg.amp!r}")
    if device.type == "cuda":
        return torch.bfloat16 if torch.cuda.is_bf16_supported() else torch.float16
    return None


def _atomic_torch_save(obj: object, path: Path) -> None:
    tmp = path.with_name(path.name + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


class Trainer:
    """One process of a (possibly distributed) training run."""

    def __init__(self, cfg: TrainConfig) -> None:
        from plana3r_core.model import build_model, init_from_dust3r

        self.cfg = cfg
        self.out_dir = Path(cfg.out_dir)
        self.world = int(os.environ.get("WORLD_SIZE", "1"))
        self.rank = int(os.environ.get("RANK", "0"))
        self.distributed = self.world > 1
        self.device = _resolve_device(cfg.device)
        if self.distributed and not dist.is_initialized():
            if self.device.type == "cuda":
                local = int(os.environ.get("LOCAL_RANK", "0"))
                torch.cuda.set_device(local)
                self.device = torch.device("cuda", local)
            dist.init_process_group("nccl" if self.device.type == "cuda" else "gloo")
        if cfg.threads:
            torch.set_num_threads(cfg.threads)
        if self.device.type == "cuda":
            torch.backends.cuda.matmul.allow_tf32 = True
            torch.backends.cudnn.allow_tf32 = True
        torch.manual_seed(cfg.seed)
        self.model = build_model(cfg.model).to(self.device)
        if cfg.init_weights:
            from plana3r_core.model import load_checkpoint

            src = load_checkpoint(cfg.init_weights, name=cfg.model)
            self.model.load_state_dict(src.state_dict())
            log.info("initialised all weights from %s", cfg.init_weights)
        if cfg.init_dust3r:
            loaded = init_from_dust3r(self.model, cfg.init_dust3r)
            log.info("initialised %d backbone tensors from %s", len(loaded), cfg.init_dust3r)
        self.patch_size = self.model.config.patch_size
        self.predicts_fov = self.model.config.predicts_fov
        decay, no_decay = [], []
        for _, p in self.model.named_parameters():
            if p.requires_grad:
                (no_decay if p.ndim <= 1 else decay).append(p)
        self.optimizer = torch.optim.AdamW(
            [{"params": decay, "weight_decay": cfg.weight_decay}, {"params": no_decay, "weight_decay": 0.0}],
            lr=cfg.lr,
            betas=cfg.betas,
        )
        self.amp_dtype = _amp_dtype(cfg, self.device)
        self.scaler = torch.amp.GradScaler(self.device.type, enabled=self.amp_dtype == torch.float16)
        self.step = 0
        self.best_val = math.inf
        self.elapsed_s = 0.0
        self.samples_seen = 0
        self.net: nn.Module = self.model
        if self.distributed:
            ids = [self.device.index] if self.device.type == "cuda" else None
            self.net = nn.parallel.DistributedDataParallel(
                self.model, device_ids=ids, find_unused_parameters=True
            )
        self._val: list[dict[str, Tensor]] | None = None
        if self.rank == 0:
            self.out_dir.mkdir(parents=True, exist_ok=True)

    # ------------------------------------------------------------------------------------------ checkpoints
    @property
    def last_path(self) -> Path:
        return self.out_dir / "checkpoint-last.pt"

    def state(self) -> dict:
        return {
            "model": self.model.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "scaler": self.scaler.state_dict(),
            "step": self.step,
            "best_val": self.best_val,
            "elapsed_s": self.elapsed_s,
            "samples_seen": self.samples_seen,
            "rng_cpu": torch.get_rng_state(),
            "config": self.cfg.to_json(),
            "model_name": self.cfg.model,
            "model_config": config_to_json(self.model.config),
        }

    def save(self, best: bool = False) -> None:
        if self.rank != 0:
            return
        st = self.state()
        _atomic_torch_save(st, self.last_path)
        if best:
            _atomic_torch_save(st, self.out_dir / "checkpoint-best.pt")
        if self.cfg.keep_every and self.step % self.cfg.keep_every == 0:
            _atomic_torch_save(st, self.out_dir / f"checkpoint-{self.step}.pt")
        if self.cfg.export_weights:
            self.export(Path(self.cfg.export_weights))
        log.info("checkpoint at step %d -> %s", self.step, self.last_path)

    def export(self, path: Path) -> None:
        from plana3r_core.model import save_safetensors

        tmp = path.with_name(path.stem + ".tmp.safetensors")
        save_safetensors(self.model, tmp)
        os.replace(tmp, path)

    def load(self, path: str | Path) -> None:
        st = torch.load(path, map_location=self.device, weights_only=True)
        if st.get("model_name") != self.cfg.model:
            raise ValueError(f"{path} is a checkpoint of {st.get('model_name')!r}, not {self.cfg.model!r}")
        trained = config_from_json(st["model_config"]) if "model_config" in st else self.model.config
        if trained != self.model.config:
            raise ValueError(
                f"{path} was trained with another {self.cfg.model!r} config than the registered one "
                f"(e.g. canonical_focal {trained.canonical_focal} vs {self.model.config.canonical_focal}): "
                "start a new run folder from its exported weights"
            )
        self.model.load_state_dict(st["model"])
        self.optimizer.load_state_dict(st["optimizer"])
        self.scaler.load_state_dict(st["scaler"])
        self.step = int(st["step"])
        self.best_val = float(st["best_val"])
        self.elapsed_s = float(st["elapsed_s"])
        self.samples_seen = int(st["samples_seen"])
        torch.set_rng_state(st["rng_cpu"].cpu())
        log.info("resumed from %s at step %d", path, self.step)
        if self.rank == 0:
            self._truncate_metrics(self.step)

    def maybe_resume(self) -> bool:
        if self.last_path.is_file():
            self.load(self.last_path)
            return True
        return False

    # ------------------------------------------------------------------------------------------------ steps
    def rendering(self, step: int) -> bool:
        cfg = self.cfg
        if step < cfg.no_render_epochs * cfg.epoch_steps:
            return False
        return step % max(cfg.render_every, 1) == 0

    def _to_device(self, batch: dict[str, Tensor]) -> dict[str, Tensor]:
        return {k: v.to(self.device, non_blocking=True) for k, v in batch.items()}

    def forward_loss(
        self, batch: dict[str, Tensor], render: bool, net: nn.Module | None = None
    ) -> tuple[Tensor, dict[str, Tensor]]:
        """Objective of one batch through `net` (default: the DDP-wrapped training module)."""
        cfg = self.cfg
        img = batch["rgb"] * 2 - 1
        if self.predicts_fov:
            H, W = img.shape[-2:]
            batch = dict(batch, fov_gt=intrinsics_to_fov(batch["K"], H, W))
        with torch.autocast(
            self.device.type, dtype=self.amp_dtype or torch.float32, enabled=self.amp_dtype is not None
        ):
            out = (net or self.net)(
                img[:, 0],
                img[:, 1],
                batch["K"][:, 0],
                batch["K"][:, 1],
                batch["T_1_from_2"],
                clamp_depth=render,  # published warm-up: no clamp, no rasterization
                with_primitives=render,
            )
        out = _to_float(out)
        rcfg = RenderLossConfig(
            enabled=render, max_samples=cfg.render_max_samples, backend=cfg.render_backend
        )
        scale_free = None if cfg.real_metric else batch["seed"] < 0  # real samples have negative seeds
        return compute_objective(out, batch, cfg.weights, self.patch_size, rcfg, scale_free=scale_free)

    def train_step(self, batch: dict[str, Tensor]) -> dict[str, float]:
        cfg = self.cfg
        self.net.train()
        lr = lr_at(self.step, cfg)
        for g in self.optimizer.param_groups:
            g["lr"] = lr
        render = self.rendering(self.step)
        batch = self._to_device(batch)
        loss, terms = self.forward_loss(batch, render)
        self.optimizer.zero_grad(set_to_none=True)
        finite = bool(torch.isfinite(loss))
        if self.distributed:  # all ranks must agree to skip
            flag = torch.tensor([1.0 if finite else 0.0], device=self.device)
            dist.all_reduce(flag, op=dist.ReduceOp.MIN)
            finite = bool(flag.item() > 0)
        grad_norm = float("nan")
        if finite:
            self.scaler.scale(loss).backward()
            self.scaler.unscale_(self.optimizer)
            grad_norm = float(torch.nn.utils.clip_grad_norm_(self.model.parameters(), cfg.grad_clip))
            self.scaler.step(self.optimizer)
            self.scaler.update()
        else:
            log.warning("step %d: non-finite loss, update skipped", self.step)
        self.step += 1
        self.samples_seen += batch["rgb"].shape[0] * self.world
        rec = {"loss": float(loss.detach()), "lr": lr, "grad_norm": grad_norm, "render": render}
        rec.update({k: float(v.detach()) for k, v in terms.items()})
        return rec

    # ------------------------------------------------------------------------------------------- validation
    @torch.no_grad()
    def validate(self) -> dict[str, float]:
        """Patch + pose loss and quick metrics on fixed held-out pairs (VAL_SEED_BASE...)."""
        if self._val is None:
            # procedural textures only, so that runs with and without photo textures validate alike
            data = dataclasses.replace(self.cfg.data, photo_textures=None)
            self._val = [
                _collate([generate_pair(VAL_SEED_BASE + i, data)]) for i in range(self.cfg.val_pairs)
            ]
        self.net.eval()
        losses, absrel, rot = [], [], []
        for b in self._val:
            b = self._to_device(b)
            # the bare module: rank 0 validates alone, and DDP's forward could start collectives
            loss, _ = self.forward_loss(b, render=False, net=self.model)
            losses.append(float(loss))
            img = b["rgb"] * 2 - 1
            out = self.model(img[:, 0], img[:, 1], b["K"][:, 0], b["K"][:, 1], with_primitives=False)
            d = out["views"][0]["low"]["depth"].float()
            gt = b["depth"][:, 0, :: self.patch_size, :: self.patch_size][:, : d.shape[1], : d.shape[2]]
            ok = gt > 0
            absrel.append(float(((d - gt).abs() / gt.clamp_min(1e-6))[ok].mean()))
            R = out["pose"]["T_1_from_2"][:, :3, :3].float()
            Rg = b["T_1_from_2"][:, :3, :3]
            c = ((R.transpose(1, 2) @ Rg).diagonal(dim1=1, dim2=2).sum(-1) - 1) / 2
            rot.append(float(torch.rad2deg(torch.arccos(c.clamp(-1, 1))).mean()))
        self.net.train()
        return {
            "val_loss": sum(losses) / len(losses),
            "val_depth_absrel": sum(absrel) / len(absrel),
            "val_rot_deg": sum(rot) / len(rot),
        }

    # ---------------------------------------------------------------------------------------------- metrics
    @property
    def metrics_path(self) -> Path:
        return self.out_dir / "metrics.jsonl"

    def log_metrics(self, rec: dict) -> None:
        if self.rank != 0:
            return
        with self.metrics_path.open("a") as f:
            f.write(json.dumps(rec, sort_keys=True) + "\n")

    def _truncate_metrics(self, step: int) -> None:
        """Drop records of steps after `step` (they were logged after the checkpoint we resume from)."""
        if not self.metrics_path.is_file():
            return
        keep = []
        for line in self.metrics_path.read_text().splitlines():
            try:
                if json.loads(line).get("step", 0) <= step:
                    keep.append(line)
            except json.JSONDecodeError:
                continue
        self.metrics_path.write_text("".join(k + "\n" for k in keep))

    # ------------------------------------------------------------------------------------------------- loop
    def request_stop(self, *_args) -> None:
        """Checkpoint and stop after the current step (the SIGTERM / SIGINT handler during fit)."""
        self._stop_requested = True

    def fit(self) -> int:
        """Train until cfg.steps (or stop_at / max_steps_this_run / SIGTERM).  Returns the final step."""
        self._stop_requested = False
        previous = {}
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGTERM, signal.SIGINT):
                previous[sig] = signal.signal(sig, self.request_stop)
        try:
            return self._fit()
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)

    def _fit(self) -> int:
        cfg = self.cfg
        stop_at = datetime.fromisoformat(cfg.stop_at).astimezone(UTC) if cfg.stop_at else None
        run_steps = 0
        window_t, window_n = time.perf_counter(), 0
        stream = _batches(cfg, self.step, self.rank, self.world)
        while self.step < cfg.steps:
            t0 = time.perf_counter()
            batch = next(stream)
            t_data = time.perf_counter() - t0
            rec = self.train_step(batch)
            dt = time.perf_counter() - t0
            self.elapsed_s += dt
            run_steps += 1
            window_n += 1
            if self.step % cfg.log_every == 0 or self.step == 1:
                now = time.perf_counter()
                rec.update(
                    step=self.step,
                    epoch=self.step // cfg.epoch_steps,
                    time=datetime.now(UTC).isoformat(timespec="seconds"),
                    step_s=(now - window_t) / window_n,
                    data_s=t_data,
                    elapsed_s=self.elapsed_s,
                    samples=self.samples_seen,
                )
                window_t, window_n = now, 0
                self.log_metrics(rec)
                log.info(
                    "step %d loss %.4f lr %.2e (%.2f s/step)",
                    self.step,
                    rec["loss"],
                    rec["lr"],
                    rec["step_s"],
                )
            stop = (
                self._stop_requested
                or (stop_at is not None and datetime.now(UTC) >= stop_at)
                or (cfg.max_steps_this_run is not None and run_steps >= cfg.max_steps_this_run)
            )
            if self.distributed:
                flag = torch.tensor([1.0 if stop else 0.0], device=self.device)
                dist.all_reduce(flag, op=dist.ReduceOp.MAX)
                stop = bool(flag.item() > 0)
            best = False
            if cfg.val_every and self.step % cfg.val_every == 0 and self.rank == 0:
                val = self.validate()
                best = val["val_loss"] < self.best_val
                self.best_val = min(self.best_val, val["val_loss"])
                self.log_metrics({"step": self.step, **val})
                log.info("validation at step %d: %s", self.step, val)
            if self.step % cfg.ckpt_every == 0 or stop or self.step >= cfg.steps or best:
                self.save(best=best)
            if stop:
                log.info("stopping at step %d (stop condition)", self.step)
                break
        if self.distributed:
            dist.barrier()
        return self.step


def _to_float(x):
    """Cast autocast outputs back to float32 for the losses (no-op without AMP)."""
    if isinstance(x, Tensor):
        return x.float() if x.is_floating_point() and x.dtype != torch.float64 else x
    if isinstance(x, dict):
        return {k: _to_float(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_to_float(v) for v in x]
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return dataclasses.replace(
            x,
            **{
                f.name: _to_float(getattr(x, f.name))
                for f in dataclasses.fields(x)
                if isinstance(getattr(x, f.name), Tensor)
            },
        )
    return x
