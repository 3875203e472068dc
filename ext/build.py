"""`plana3r build-ext`: compile the native rasterizer ahead of time, say where it is cached, self-check it.

The self-check (`plana3r_ext.selfcheck`, the same one the worker runs at start-up) renders a small scene
with the compiled op (CPU, and CUDA when available) and compares it with the torch reference, forward and
backward; the command fails (exit 1) if the build fails or the results disagree.
"""

from __future__ import annotations

import argparse
import sys


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--verbose", action="store_true", help="show the compiler output")
    parser.add_argument("--no-check", action="store_true", help="skip the self-check render")


def run(args: argparse.Namespace) -> int:
    import torch
    from plana3r_ext.loader import ExtensionBuildError, load
    from plana3r_ext.selfcheck import self_check

    try:
        info = load(verbose=args.verbose)
    except ExtensionBuildError as e:
        print(f"plana3r build-ext: {e}", file=sys.stderr)  # noqa: T201 (CLI output)
        return 1
    has_cuda = bool(torch.ops.plana3r.has_cuda())
    kind = "CPU + CUDA" if has_cuda else "CPU only"
    how = "compiled" if info.compiled else "loaded (cached build)"
    print(f"native extension {how}: {info.directory} ({kind}, {info.seconds:.1f} s)")  # noqa: T201
    if args.no_check:
        return 0
    devices = ["cpu"] + (["cuda"] if has_cuda and torch.cuda.is_available() else [])
    ok = True
    for device in devices:
        result = self_check(device)
        print(result.message())  # noqa: T201
        ok &= result.ok
    return 0 if ok else 1
