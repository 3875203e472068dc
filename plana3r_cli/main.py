"""The `plana3r` command line: the command table and `main` (the console script's entry point).

Each subcommand lives in its own module, imported only when that subcommand runs, so `plana3r --help` stays
fast and no subcommand pays for another's imports (torch, the native extension, FastAPI...). A command
module provides two functions:

    configure(parser: argparse.ArgumentParser) -> None    # add its arguments
    run(args: argparse.Namespace) -> int                  # do the work, return the exit code
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys

# command path -> (module, one-line help)
COMMANDS: dict[tuple[str, ...], tuple[str, str]] = {
    ("build-ext",): ("plana3r_ext.build", "compile the native splatting extension ahead of time"),
    ("reconstruct",): (
        "plana3r_core.commands.reconstruct",
        "reconstruct planes from images, write artifacts",
    ),
    ("train",): ("plana3r_core.train.command", "train a Plana3R model"),
    ("eval",): ("plana3r_core.evaluation.command", "evaluate a model against baselines"),
    ("serve",): ("service.serve", "start Redis (if needed), workers and the API on this machine"),
    ("worker",): ("worker.command", "run one RQ worker process (scale-out)"),
    ("submit",): ("service.client", "submit images to a running server and download the results"),
    ("bench", "render"): ("bench.render", "renderer speed: reference vs compiled"),
    ("bench", "model"): ("bench.model", "per-stage model/pipeline timings"),
    ("bench", "planes"): ("bench.planes", "merge + segmentation + export timings"),
    ("bench", "service"): ("bench.service", "API submit latency and overhead"),
}


def _usage(group: str | None = None) -> str:
    keys = [k for k in COMMANDS if group is None or k[0] == group]
    width = max(len(" ".join(k)) for k in keys)
    head = f"usage: plana3r {group} COMMAND [options]" if group else "usage: plana3r COMMAND [options]"
    lines = [head, "", "commands:"]
    lines += [f"  {' '.join(k):<{width}}  {COMMANDS[k][1]}" for k in keys]
    lines += ["", "`plana3r COMMAND --help` describes a command's options."]
    if group is None:
        lines += ["`plana3r --version` prints the version."]
    return "\n".join(lines)


def _groups() -> set[str]:
    return {k[0] for k in COMMANDS if len(k) > 1}


def version() -> str:
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as dist_version

    try:
        return dist_version("plana3r")
    except PackageNotFoundError:  # run from a checkout that was not installed
        return "unknown (not installed)"


def _resolve(argv: list[str]) -> tuple[tuple[str, ...], list[str]] | None:
    for length in (2, 1):
        key = tuple(argv[:length])
        if key in COMMANDS:
            return key, argv[length:]
    return None


def main(argv: list[str] | None = None) -> int:
    # OpenMP's default spin-waiting makes 2 threads collapse on a busy (shared) CPU; measured 2-4x slower
    # for the renderer and the model (docs/benchmarks.md).  Must be set before torch loads libgomp.
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage())
        return 0
    if argv[0] in ("-V", "--version"):
        print(f"plana3r {version()}")
        return 0
    if argv[0] in _groups() and (len(argv) == 1 or argv[1] in ("-h", "--help")):
        print(_usage(argv[0]))
        return 0
    found = _resolve(argv)
    if found is None:
        group = argv[0] if argv[0] in _groups() else None
        print(f"plana3r: unknown command {' '.join(argv[:2])!r}\n\n{_usage(group)}", file=sys.stderr)
        return 2
    key, rest = found
    module_name, help_text = COMMANDS[key]
    module = importlib.import_module(module_name)
    parser = argparse.ArgumentParser(prog="plana3r " + " ".join(key), description=help_text)
    parser.add_argument("--log-level", default="INFO", help="logging level (default INFO)")
    module.configure(parser)
    args = parser.parse_args(rest)
    logging.basicConfig(
        level=args.log_level.upper(), format="%(asctime)s %(levelname)s %(name)s: %(message)s"
    )
    return int(module.run(args) or 0)
