"""One torchrun process of the DDP smoke test (tests/train/test_trainer.py::test_ddp_two_gloo_processes)."""

from __future__ import annotations

import dataclasses
import json
import os
import sys
from pathlib import Path

import torch

from plana3r_core.data.cameras import CameraConfig
from plana3r_core.data.synthetic import SyntheticConfig
from plana3r_core.train.trainer import TrainConfig, Trainer, synthetic_batch


def checksum(model: torch.nn.Module) -> float:
    return float(sum(p.detach().double().sum() * (i + 1) for i, p in enumerate(model.parameters())))


def main() -> None:
    out = Path(sys.argv[1])
    data = SyntheticConfig(camera=dataclasses.replace(CameraConfig(), width=64, height=48))
    cfg = TrainConfig(
        out_dir=str(out / "run"), steps=2, batch_size=2, lr=1e-3, warmup_steps=1, val_every=2, val_pairs=1,
        ckpt_every=100, log_every=1, threads=1, device="cpu", data=data,
    )  # fmt: skip
    tr = Trainer(cfg)
    init = checksum(tr.model)
    first_seed = int(synthetic_batch(0, cfg, tr.rank, tr.world)["seed"][0])
    tr.fit()
    rank = int(os.environ["RANK"])
    (out / f"rank{rank}.json").write_text(
        json.dumps(
            {
                "world": tr.world,
                "checksum": checksum(tr.model),
                "init_checksum": init,
                "first_seed": first_seed,
            }
        )
    )
    torch.distributed.destroy_process_group()


if __name__ == "__main__":
    main()
