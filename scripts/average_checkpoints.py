"""Uniform average of the weights of several checkpoints of one run (a "model soup" of its last stretch).

All checkpoints must share one config (written with the result). See docs/model_tiny.md, "Run 8", for
whether it pays.

    .venv/bin/python scripts/average_checkpoints.py OUT.safetensors CKPT [CKPT ...]
"""

from __future__ import annotations

import argparse
import sys

from plana3r_core.model import average_weights, load_checkpoint, save_safetensors


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out")
    ap.add_argument("checkpoints", nargs="+")
    ap.add_argument("--model", default="tiny")
    args = ap.parse_args(argv)
    models = [load_checkpoint(p, name=args.model) for p in args.checkpoints]
    path = save_safetensors(average_weights(models), args.out)
    sys.stdout.write(f"{path}: mean of {len(models)} checkpoints\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
