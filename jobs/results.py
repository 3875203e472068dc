"""The result store: one folder per job on a volume shared by the API and the workers.

    {data_dir}/jobs/{id}/inputs/{k}.{jpg|png|webp}   uploaded images, renamed by index (client file names
                                                     never reach the filesystem)
    {data_dir}/jobs/{id}/inputs/request.json         intrinsics (one per image) and options
    {data_dir}/jobs/{id}/artifacts/                  written by the worker into a temp folder, then renamed

Paths are only ever built from a validated job id and names from fixed whitelists, so nothing a client
sends can point outside the store.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

from jobs.manifest import ARTIFACT_FILES, VIEW_NAMES
from jobs.store import valid_job_id


class ResultStore:
    def __init__(self, root: Path, fsync: bool = False):
        self.root = Path(root)
        self.fsync = fsync
        self.jobs = self.root / "jobs"

    def ensure(self) -> None:
        self.jobs.mkdir(parents=True, exist_ok=True)

    def job_dir(self, job_id: str) -> Path:
        if not valid_job_id(job_id):
            raise ValueError("invalid job id")
        return self.jobs / job_id

    def inputs_dir(self, job_id: str) -> Path:
        return self.job_dir(job_id) / "inputs"

    def artifacts_dir(self, job_id: str) -> Path:
        return self.job_dir(job_id) / "artifacts"

    # ---- inputs (API side)
    def write_inputs(self, job_id: str, images: list[tuple[bytes, str]], request: dict[str, Any]) -> None:
        """Write the images (bytes, extension) and the request atomically: temp folder, (fsync), rename.

        The job folder is new (job ids are random), so the temp folder inside it needs no random name; on any
        failure the whole job folder is removed, leaving nothing behind."""
        job_dir = self.job_dir(job_id)
        try:
            os.mkdir(job_dir)
        except FileNotFoundError:  # the store's root was removed (or never made): recreate it once
            self.ensure()
            os.mkdir(job_dir)
        try:
            tmp = os.path.join(job_dir, ".inputs-tmp")
            os.mkdir(tmp)
            for k, (data, ext) in enumerate(images):
                _write(os.path.join(tmp, f"{k}.{ext}"), data, self.fsync)
            req = json.dumps(request, sort_keys=True).encode()
            _write(os.path.join(tmp, "request.json"), req, self.fsync)
            os.rename(tmp, os.path.join(job_dir, "inputs"))
            if self.fsync:
                _fsync_dir(job_dir)
                _fsync_dir(self.jobs)
        except BaseException:
            shutil.rmtree(job_dir, ignore_errors=True)
            raise

    # ---- inputs (worker side)
    def read_inputs(self, job_id: str) -> tuple[list[Path], dict[str, Any]]:
        d = self.inputs_dir(job_id)
        request = json.loads((d / "request.json").read_text())
        paths = sorted((p for p in d.iterdir() if p.stem.isdigit()), key=lambda p: int(p.stem))
        return paths, request

    # ---- artifacts (worker side)
    def new_artifacts_tmp(self, job_id: str) -> Path:
        d = self.job_dir(job_id)
        d.mkdir(parents=True, exist_ok=True)
        return Path(tempfile.mkdtemp(prefix=".artifacts-", dir=d))

    def publish(self, job_id: str, tmp: Path) -> None:
        """Make a finished temp folder the job's artifacts in one rename (readers see all or nothing)."""
        final = self.artifacts_dir(job_id)
        if final.exists():  # a retried attempt: replace the older output
            old = final.with_name(f".old-{os.getpid()}-{final.name}")
            os.rename(final, old)
            os.rename(tmp, final)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.rename(tmp, final)
        _fsync_dir(final.parent)

    # ---- artifacts (API side)
    def artifact(self, job_id: str, name: str) -> Path | None:
        if name not in ARTIFACT_FILES:
            return None
        p = self.artifacts_dir(job_id) / name
        return p if p.is_file() else None

    def view_artifact(self, job_id: str, k: int, name: str) -> Path | None:
        if name not in VIEW_NAMES or k < 0:
            return None
        p = self.artifacts_dir(job_id) / "views" / str(k) / f"{name}.png"
        return p if p.is_file() else None

    def list_artifacts(self, job_id: str) -> list[str]:
        d = self.artifacts_dir(job_id)
        if not d.is_dir():
            return []
        return sorted(str(p.relative_to(d)) for p in d.rglob("*") if p.is_file())

    def remove(self, job_id: str) -> None:
        shutil.rmtree(self.job_dir(job_id), ignore_errors=True)


def _write(path: str | Path, data: bytes, fsync: bool) -> None:
    with open(path, "wb") as f:
        f.write(data)
        if fsync:
            f.flush()
            os.fsync(f.fileno())


def _fsync_dir(path: str | Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
