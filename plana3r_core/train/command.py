"""`plana3r train`: train a Plana3R model on synthetic indoor pairs (single process or under torchrun).

    plana3r train --out /work/runs/tiny --steps 20000 --batch-size 4 --threads 1
    torchrun --nproc_per_node 2 -m plana3r_cli train --out runs/ddp --device cpu     # DDP (gloo on CPU)

An existing `checkpoint-last.pt` in --out is resumed automatically (use --no-resume to refuse that).
"""

from __future__ import annotations

import argparse
import logging

log = logging.getLogger(__name__)


def configure(parser: argparse.ArgumentParser) -> None:
    from plana3r_core.train.trainer import TrainConfig

    d = TrainConfig(out_dir="")
    a = parser.add_argument
    a("--out", required=True, help="run folder: checkpoints, metrics.jsonl, config.json")
    a("--model", default=d.model, help="registered model config (default tiny)")
    a("--steps", type=int, default=d.steps, help="total optimiser steps (LR schedule horizon)")
    a("--batch-size", type=int, default=d.batch_size, help="samples per process and step")
    a("--no-symmetrize", action="store_true", help="do not add the view-swapped copy of every pair")
    a("--lr", type=float, default=d.lr)
    a("--min-lr", type=float, default=d.min_lr)
    a("--warmup-steps", type=int, default=d.warmup_steps, help="linear LR warm-up steps")
    a("--weight-decay", type=float, default=d.weight_decay)
    a("--grad-clip", type=float, default=d.grad_clip)
    a("--amp", default=d.amp, choices=["auto", "off", "bf16", "fp16"])
    a(
        "--epoch-steps",
        type=int,
        default=d.epoch_steps,
        help="steps per epoch (data are generated on the fly)",
    )
    a("--no-render-epochs", type=int, default=d.no_render_epochs, help="warm-up epochs without rendering")
    a("--render-every", type=int, default=d.render_every, help="render losses every n steps after warm-up")
    a("--render-max-samples", type=int, default=None, help="render only the first n samples of a batch")
    a("--render-backend", default=None, choices=["reference", "compiled"], help="renderer (default compiled)")
    a("--ckpt-every", type=int, default=d.ckpt_every)
    a("--keep-every", type=int, default=d.keep_every, help="keep checkpoint-{step}.pt every n steps")
    a("--log-every", type=int, default=d.log_every)
    a("--val-every", type=int, default=d.val_every)
    a("--val-pairs", type=int, default=d.val_pairs)
    a("--seed", type=int, default=d.seed)
    a("--seed-offset", type=int, default=d.seed_offset, help="first synthetic training seed")
    a("--threads", type=int, default=None, help="torch CPU threads")
    a("--device", default=d.device, help="auto, cpu, cuda, cuda:1 ...")
    a("--export-weights", default=None, help="write the latest weights (safetensors) here at each checkpoint")
    a("--init-dust3r", default=None, help="initialise the backbone from a DUSt3R/CroCo checkpoint")
    a(
        "--init-weights",
        default=None,
        help="start from these model weights (fresh optimizer; ignored on resume)",
    )
    a("--stop-at", default=None, help="ISO time (e.g. 2026-12-13T04:35:00+00:00): checkpoint and stop then")
    a("--max-steps-this-run", type=int, default=None, help="stop after this many steps of this process")
    a("--workers", type=int, default=0, help="data-generating worker processes (0 = in the training process)")
    a("--real-data", default=None, help="packed real training split (.npz; plana3r_core.data.realpack)")
    a("--real-pairs", type=int, default=1, help="pairs per process and step from --real-data (default 1)")
    a("--synthetic", default="default", choices=["default", "real-stats"],
      help="synthetic training rooms: default, or real-stats (synthetic.real_statistics_config)")  # fmt: skip
    a("--real-scale-free", action="store_true",
      help="supervise the real samples up to scale only (their GT depth and translation are scaled to the "
      "prediction's median scale): the metric scale is learnt from the synthetic rooms alone")  # fmt: skip
    a("--photo-textures", default=None,
      help="texture a fraction of the synthetic rooms' surfaces with crops of the photos of this packed real "
      "training split (.npz; plana3r_core.data.phototex)")  # fmt: skip
    a("--photo-fraction", type=float, default=0.5, help="fraction of a room's materials given a photo")
    a("--photo-metric", action="store_true",
      help="print each photo texture at its real width (its crop's median depth × side / fx) instead of "
      "across its rectangle, so that real objects keep their size (phototex.py)")  # fmt: skip
    a("--clutter", type=int, nargs=2, default=None, metavar=("MIN", "MAX"),
      help="non-planar clutter objects per synthetic room (plana3r_core.data.clutter), e.g. 2 8")  # fmt: skip
    a("--close-ups", type=float, default=0.0, metavar="FRACTION",
      help="fraction of synthetic pairs that are close-ups of furniture tops and faces from 0.4-1.5 m "
      "(plana3r_core.data.cameras.sample_close), e.g. 0.4")  # fmt: skip
    a("--tabletop", type=int, nargs=2, default=None, metavar=("MIN", "MAX"),
      help="small objects on the synthetic rooms' furniture tops (clutter.add_tabletop), "
      "e.g. 2 6")  # fmt: skip
    a("--room-size", type=float, nargs=2, default=None, metavar=("MIN", "MAX"),
      help="side lengths of the synthetic rooms in metres, each side uniform in [MIN, MAX] (default 3 7: "
      "scene.SceneConfig), e.g. 3 12 for halls and corridors whose far walls are 5-10 m away")  # fmt: skip
    a("--no-resume", action="store_true", help="fail instead of resuming an existing run folder")
    a("--width", type=int, default=None, help="synthetic image width (default: the model's working size)")
    a("--height", type=int, default=None, help="synthetic image height")


def config_from_args(args: argparse.Namespace):
    import dataclasses

    from plana3r_core.data.cameras import CameraConfig
    from plana3r_core.data.synthetic import SyntheticConfig
    from plana3r_core.model import get_config
    from plana3r_core.train.trainer import TrainConfig

    mcfg = get_config(args.model)
    width = args.width or mcfg.long_side
    height = args.height or (width * 3 // 4) // mcfg.patch_size * mcfg.patch_size
    for name, v in (("width", width), ("height", height)):
        if v % mcfg.patch_size:
            raise ValueError(f"--{name} {v} must be a multiple of the patch size {mcfg.patch_size}")
    if args.batch_size < 1 or (not args.no_symmetrize and args.batch_size % 2):
        raise ValueError("--batch-size must be >= 1 (and even unless --no-symmetrize)")
    data = SyntheticConfig(camera=dataclasses.replace(CameraConfig(), width=width, height=height))
    if getattr(args, "synthetic", "default") == "real-stats":
        from plana3r_core.data.synthetic import real_statistics_config

        data = real_statistics_config(width, height)
    if getattr(args, "clutter", None):
        lo, hi = args.clutter
        if not 0 <= lo <= hi:
            raise ValueError(f"--clutter {lo} {hi}: need 0 <= MIN <= MAX")
        data = dataclasses.replace(data, clutter_count=(lo, hi))
    if getattr(args, "tabletop", None):
        lo, hi = args.tabletop
        if not 0 <= lo <= hi:
            raise ValueError(f"--tabletop {lo} {hi}: need 0 <= MIN <= MAX")
        data = dataclasses.replace(data, tabletop_count=(lo, hi))
    if getattr(args, "room_size", None):
        lo, hi = args.room_size
        if not 2.0 <= lo <= hi:
            raise ValueError(f"--room-size {lo} {hi}: need 2 <= MIN <= MAX (metres)")
        data = dataclasses.replace(data, scene=dataclasses.replace(data.scene, room_size=(lo, hi)))
    close = getattr(args, "close_ups", 0.0) or 0.0
    if close:
        if not 0 < close <= 1:
            raise ValueError(f"--close-ups {close} must be in (0, 1]")
        data = dataclasses.replace(data, camera=dataclasses.replace(data.camera, close_prob=close))
    if getattr(args, "photo_textures", None):
        if not 0 < args.photo_fraction <= 1:
            raise ValueError(f"--photo-fraction {args.photo_fraction} must be in (0, 1]")
        data = dataclasses.replace(
            data,
            photo_textures=args.photo_textures,
            photo_fraction=args.photo_fraction,
            photo_metric=bool(getattr(args, "photo_metric", False)),
        )
    elif getattr(args, "photo_metric", False):
        raise ValueError("--photo-metric needs --photo-textures")
    return TrainConfig(
        out_dir=args.out,
        model=args.model,
        steps=args.steps,
        batch_size=args.batch_size,
        symmetrize=not args.no_symmetrize,
        lr=args.lr,
        min_lr=args.min_lr,
        warmup_steps=args.warmup_steps,
        weight_decay=args.weight_decay,
        grad_clip=args.grad_clip,
        amp=args.amp,
        epoch_steps=args.epoch_steps,
        no_render_epochs=args.no_render_epochs,
        render_every=args.render_every,
        render_max_samples=args.render_max_samples,
        render_backend=None if args.render_backend == "compiled" else args.render_backend,
        ckpt_every=args.ckpt_every,
        keep_every=args.keep_every,
        log_every=args.log_every,
        val_every=args.val_every,
        val_pairs=args.val_pairs,
        seed=args.seed,
        seed_offset=args.seed_offset,
        threads=args.threads,
        device=args.device,
        export_weights=args.export_weights,
        init_dust3r=args.init_dust3r,
        init_weights=args.init_weights,
        stop_at=args.stop_at,
        max_steps_this_run=args.max_steps_this_run,
        workers=args.workers,
        real_data=args.real_data,
        real_pairs=args.real_pairs,
        real_metric=not getattr(args, "real_scale_free", False),
        data=data,
    )


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from plana3r_core.train.trainer import Trainer

    try:
        cfg = config_from_args(args)
    except ValueError as e:
        log.error("%s", e)
        return 2
    trainer = Trainer(cfg)
    resumed = False
    if Path(cfg.out_dir, "checkpoint-last.pt").is_file():
        if args.no_resume:
            log.error("%s already holds a run (checkpoint-last.pt); pass another --out", cfg.out_dir)
            return 2
        trainer.load(Path(cfg.out_dir, "checkpoint-last.pt"))
        resumed = True
    if trainer.rank == 0:
        Path(cfg.out_dir, "config.json").write_text(cfg.to_json() + "\n")
    log.info(
        "%s %s at step %d of %d", "resuming" if resumed else "starting", cfg.model, trainer.step, cfg.steps
    )
    trainer.fit()
    return 0
