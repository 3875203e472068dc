"""`plana3r bench model --variants pipeline,pipeline-network` prints the two-view stage's rows and what it
adds against network-only in the same run (a smoke test; timings are not asserted)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from PIL import Image

from plana3r_cli.main import main


def test_bench_twoview_rows(tmp_path: Path, synthetic_pairs, capsys) -> None:
    p = synthetic_pairs[0]
    folder = tmp_path / "pair"
    (folder / "rgb").mkdir(parents=True)
    for i, im in enumerate(p["images"]):
        Image.fromarray(im).save(folder / "rgb" / f"{i}.png")
    np.savetxt(folder / "intrinsics.txt", p["K"][0])  # the bench uses one K for both views
    out = tmp_path / "bench.json"
    variants = "pipeline,pipeline-network"
    rc = main(["bench", "model", "--models", "tiny", "--variants", variants, "--repeats", "1",
               "--images", str(folder), "--json", str(out)])  # fmt: skip
    assert rc == 0
    text = capsys.readouterr().out
    assert "two-view stage, tiny" in text and "| added per pair |" in text
    for step in ("match", "pose", "scale", "refine"):
        assert f"| {step} |" in text
    data = {m["variant"]: m for m in json.loads(out.read_text())["models"]}
    assert data["pipeline"]["stages_ms"]["match"] > 0
    assert data["pipeline-network"]["stages_ms"]["match"] == 0
    assert data["pipeline-network"]["pose_source"] == "network"


def test_bench_steps_table(tmp_path: Path, synthetic_pairs, capsys) -> None:
    """--steps: every budgeted step (the reserved gravity and snap too) with its median and budget, the CPU
    of each pipeline step function, and the pipeline's own functions back in place afterwards."""
    from bench.model import STEP_BUDGET_MS
    from plana3r_core import pipeline

    originals = {n: getattr(pipeline, n) for n in ("_twoview", "_refine", "build_planes")}
    p = synthetic_pairs[0]
    folder = tmp_path / "pair"
    (folder / "rgb").mkdir(parents=True)
    for i, im in enumerate(p["images"]):
        Image.fromarray(im).save(folder / "rgb" / f"{i}.png")
    np.savetxt(folder / "intrinsics.txt", p["K"][0])
    out = tmp_path / "bench.json"
    rc = main(["bench", "model", "--models", "tiny", "--variants", "pipeline", "--repeats", "2",
               "--images", str(folder), "--steps", "--json", str(out)])  # fmt: skip
    assert rc == 0
    text = capsys.readouterr().out
    (m,) = json.loads(out.read_text())["models"]
    for step, budget in STEP_BUDGET_MS.items():
        assert f"| {step} | {m['stages_ms'].get(step, 0.0):.1f} |" in text and f"| {budget:.0f} |" in text
    assert m["step_cpu_ms"]["twoview"] > 0 and m["step_cpu_ms"]["build_planes"] > 0
    assert sum(m["step_cpu_ms"].values()) <= m["cpu_ms"] * 1.01  # the steps are inside reconstruct's CPU time
    assert len(m["runs_ms"]) == 2 and "| **total** |" in text
    assert {n: getattr(pipeline, n) for n in originals} == originals


def test_bench_without_the_real_pair_says_so(tmp_path: Path, monkeypatch, capsys) -> None:
    """A checkout with no shared data sets beside it (a worktree elsewhere) times noise images: the header
    says so loudly."""
    from bench.model import SHARED_ENV

    monkeypatch.setenv(SHARED_ENV, str(tmp_path / "nothing"))
    rc = main(["bench", "model", "--models", "tiny", "--variants", "pipeline-network", "--repeats", "1"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "pair: synthetic 640x480" in text and "WARNING: no real pair" in text
