"""`plana3r submit IMG1 IMG2 [...] [--intrinsics FILE] --server URL [--api-key KEY] --out DIR`
[--baseline METRES | --known-distance X1,Y1,X2,Y2,METRES | --poses FILE]

Uploads the images, shows a progress bar while the job runs, and downloads every artifact of the finished
job into DIR (result.json, scene.glb, primitives.ply, views/{k}/*.png). Exit status: 0 succeeded, 1 the job
failed or was canceled, 2 the server refused the request, 3 the server could not be reached.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

from plana3r_core.commands.frame_args import add_frame_argument
from plana3r_core.commands.scale_args import add_scale_arguments, scale_from_args

MIME = {
    ".jpg": "image/jpeg",
    ".jpeg": "image/jpeg",
    ".png": "image/png",
    ".webp": "image/webp",
    ".heic": "image/heic",
    ".heif": "image/heif",
}


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("images", nargs="+", type=Path, help="2-16 images, in view order")
    parser.add_argument(
        "--intrinsics",
        type=Path,
        default=None,
        help=(
            "3x3 K text file (one K for all views), or JSON: {fx,fy,cx,cy}, a list of those (one per view), "
            "a 3x3 matrix or a list of 3x3 matrices; in pixels of the upright photos. Default: the server "
            "takes each photo's K from its EXIF, else a prior"
        ),
    )
    parser.add_argument("--server", required=True, help="e.g. http://127.0.0.1:8000")
    parser.add_argument(
        "--api-key", default=os.environ.get("PLANA3R_API_KEY"), help="default $PLANA3R_API_KEY"
    )
    parser.add_argument("--out", type=Path, required=True, help="folder for the downloaded artifacts")
    parser.add_argument("--model", default=None, help="options.model (default: the server's default)")
    parser.add_argument("--options", default=None, help="options as JSON (merged with --model)")
    parser.add_argument("--idempotency-key", default=None, help="retry-safe submission key")
    parser.add_argument(
        "--timeout", type=float, default=1800.0, help="give up waiting after this many seconds"
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_frame_argument(parser, default=None)  # --frame -> options.frame
    add_scale_arguments(parser)  # --baseline, --known-distance, --poses -> options.scale


def _k_to_dict(m: Any) -> dict[str, float]:
    if isinstance(m, dict):
        return {k: float(m[k]) for k in ("fx", "fy", "cx", "cy")}
    return {"fx": float(m[0][0]), "fy": float(m[1][1]), "cx": float(m[0][2]), "cy": float(m[1][2])}


def load_intrinsics(path: Path) -> dict[str, float] | list[dict[str, float]]:
    """The `intrinsics` form value from a K file (text 3x3, or JSON in one of the accepted shapes)."""
    text = path.read_text()
    try:
        value = json.loads(text)
    except json.JSONDecodeError:
        import numpy as np

        K = np.loadtxt(path, dtype=np.float64).reshape(3, 3)
        return _k_to_dict(K.tolist())
    if isinstance(value, dict):
        return _k_to_dict(value)
    if (
        isinstance(value, list)
        and len(value) == 3
        and all(isinstance(r, list) and len(r) == 3 and not isinstance(r[0], list) for r in value)
    ):
        return _k_to_dict(value)  # one 3x3 matrix
    if isinstance(value, list):
        return [_k_to_dict(v) for v in value]
    raise ValueError(f"{path}: not an intrinsics file")


class ProgressBar:
    def __init__(self, enabled: bool):
        self.enabled = enabled
        self.tty = sys.stderr.isatty()
        self.last = ""
        self.last_stage: str | None = None

    def show(self, status: str, stage: str | None, fraction: float) -> None:
        width = 30
        filled = int(round(fraction * width))
        line = f"[{'#' * filled}{'.' * (width - filled)}] {fraction * 100:5.1f}%  {status:<9} {stage or ''}"
        if line == self.last:
            return
        self.last = line
        if not self.enabled:
            return
        if self.tty:
            sys.stderr.write("\r" + line.ljust(70))
            sys.stderr.flush()
        elif stage != self.last_stage:  # a log file: one line per stage
            sys.stderr.write(line + "\n")
        self.last_stage = stage

    def done(self) -> None:
        if self.enabled and self.tty and self.last:
            sys.stderr.write("\n")


def _problem_text(r: Any) -> str:
    try:
        body = r.json()
        return f"{body.get('title', r.status_code)}: {body.get('detail', '')} [{body.get('type', '')}]"
    except ValueError:
        return f"HTTP {r.status_code}"


class _SubmitError(Exception):
    """Stop `plana3r submit` with this exit status, after saying why."""

    def __init__(self, code: int, message: str):
        super().__init__(message)
        self.code = code


def run(args: argparse.Namespace) -> int:
    import logging

    import httpx

    if args.log_level.upper() != "DEBUG":
        logging.getLogger("httpx").setLevel(logging.WARNING)  # one line per request is noise here
    bar = ProgressBar(not args.no_progress)
    try:
        data, files = _form(args), _image_parts(args.images)
        with httpx.Client(base_url=args.server.rstrip("/"), headers=_headers(args), timeout=60.0) as client:
            job, url = _submit(client, args.server, files, data)
            _say(f"job {job['id']} {job['status']}")
            job = _wait(client, url, job, bar, args.timeout)
            written = download_all(client, job, args.out)
    except _SubmitError as stop:
        _say(str(stop))
        return stop.code
    result = json.loads((args.out / "result.json").read_text()) if (args.out / "result.json").exists() else {}
    planes = len(result.get("planes", []))
    _say(f"job {job['id']} succeeded: {planes} planes, {len(written)} files in {args.out}")
    if result.get("scale_source") not in (None, "network"):
        _say(f"scale from {result['scale_source']} (hint / network = {result['scale']['ratio']:.3f})")
    if result.get("scale_warning"):
        _say(f"scale warning: {result['scale_warning']}")
    return 0


def _headers(args: argparse.Namespace) -> dict[str, str]:
    headers = {"Authorization": f"Bearer {args.api_key}"} if args.api_key else {}
    if args.idempotency_key:
        headers["Idempotency-Key"] = args.idempotency_key
    return headers


def _form(args: argparse.Namespace) -> dict[str, str]:
    """The form fields besides the images: `intrinsics` and `options` (JSON), where given."""
    data: dict[str, str] = {}
    try:
        if args.intrinsics:
            data["intrinsics"] = json.dumps(load_intrinsics(args.intrinsics))
        options = json.loads(args.options) if args.options else {}
    except (OSError, ValueError) as exc:
        raise _SubmitError(2, f"plana3r submit: {exc}") from exc
    if args.model:
        options["model"] = args.model
    if args.frame:
        options["frame"] = args.frame
    try:
        scale = scale_from_args(args)
    except ValueError as exc:
        raise _SubmitError(2, f"plana3r submit: {exc}") from exc
    if scale is not None:
        options["scale"] = scale
    if options:
        data["options"] = json.dumps(options)
    return data


def _image_parts(images: list[Path]) -> list[tuple[str, tuple[str, bytes, str]]]:
    """The `images` file parts, named view{k}.<ext> in view order."""
    try:
        return [
            (
                "images",
                (
                    f"view{k}{p.suffix.lower()}",
                    p.read_bytes(),
                    MIME.get(p.suffix.lower(), "application/octet-stream"),
                ),
            )
            for k, p in enumerate(images)
        ]
    except OSError as exc:
        raise _SubmitError(2, f"plana3r submit: cannot read {exc.filename}: {exc.strerror}") from exc


def _submit(client: Any, server: str, files: list, data: dict[str, str]) -> tuple[dict[str, Any], str]:
    """POST the job: its public record and its URL."""
    import httpx

    try:
        r = client.post("/v1/jobs", files=files, data=data)
    except httpx.HTTPError as exc:
        raise _SubmitError(3, f"plana3r submit: cannot reach {server}: {exc}") from exc
    if r.status_code not in (200, 202):
        raise _SubmitError(2, f"plana3r submit: refused: {_problem_text(r)}")
    job = r.json()
    return job, r.headers.get("location", f"/v1/jobs/{job['id']}")


def _wait(client: Any, url: str, job: dict[str, Any], bar: ProgressBar, timeout: float) -> dict[str, Any]:
    """Poll the job (backing off 0.2 s -> 2 s) until it has finished: the succeeded job's record."""
    import httpx

    deadline = time.time() + timeout
    delay = 0.2
    while job["status"] in ("queued", "running"):
        if time.time() > deadline:
            bar.done()
            msg = f"plana3r submit: still {job['status']} after {timeout:.0f} s; job {job['id']}"
            raise _SubmitError(1, msg)
        bar.show(job["status"], job["progress"].get("stage"), job["progress"].get("fraction", 0.0))
        time.sleep(delay)
        delay = min(delay * 1.3, 2.0)
        try:
            r = client.get(url)
        except httpx.HTTPError:
            continue  # transient: keep polling
        if r.status_code != 200:
            bar.done()
            raise _SubmitError(1, f"plana3r submit: {_problem_text(r)}")
        job = r.json()
    bar.show(job["status"], job["progress"].get("stage"), job["progress"].get("fraction", 0.0))
    bar.done()
    if job["status"] != "succeeded":
        err = job.get("error") or {}
        raise _SubmitError(1, f"job {job['id']} {job['status']}: {err.get('detail', '')}")
    return job


def download_all(client: Any, job: dict[str, Any], out: Path) -> list[Path]:
    from jobs.manifest import ARTIFACT_LINKS

    links = job["links"]
    todo: list[tuple[str, Path]] = []
    for name, (key, _) in ARTIFACT_LINKS.items():
        if links.get(key):
            todo.append((links[key], out / name))
    for k, view in enumerate(links.get("views", [])):
        for kind, href in view.items():
            todo.append((href, out / "views" / str(k) / f"{kind}.png"))
    written = []
    for href, path in todo:
        r = client.get(href)
        if r.status_code == 404:
            continue  # not produced for this job (e.g. outputs option)
        r.raise_for_status()
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".part")
        tmp.write_bytes(r.content)
        tmp.replace(path)
        written.append(path)
    return written


def _say(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)  # noqa: T201
