"""Validate glTF/GLB files with the Khronos glTF validator (npm `gltf-validator`, pinned in tools/)."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
SCRIPT = REPO / "tools" / "validate_gltf.mjs"
PACKAGE = REPO / "tools" / "node_modules" / "gltf-validator"


def validator_problem() -> str | None:
    """Why the validator cannot run here (None when it can)."""
    if shutil.which("node") is None:
        return "node is not installed"
    if not PACKAGE.is_dir():
        return f"{PACKAGE} missing: run `npm ci --prefix tools` (make install does)"
    return None


def validate(path: Path) -> dict:
    """The validator's report for one file (raises if the validator cannot run)."""
    problem = validator_problem()
    if problem:
        raise RuntimeError(problem)
    proc = subprocess.run(
        ["node", str(SCRIPT), str(path)], capture_output=True, text=True, timeout=120, check=False
    )
    if proc.returncode != 0:
        raise RuntimeError(f"gltf-validator failed: {proc.stderr.strip()}")
    return json.loads(proc.stdout)[0]


def errors(report: dict) -> list[dict]:
    return [m for m in report["issues"]["messages"] if m["severity"] == 0]
