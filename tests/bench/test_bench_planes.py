"""`plana3r bench planes` runs and reports every stage (a small configuration; timings are not asserted)."""

from __future__ import annotations

import json

from plana3r_cli.main import main


def test_bench_planes_small(tmp_path, capsys):
    out = tmp_path / "bench.json"
    rc = main(["bench", "planes", "--primitives", "400", "--width", "128", "--height", "96", "--repeat", "1",
               "--json", str(out)])  # fmt: skip
    assert rc == 0
    text = capsys.readouterr().out
    assert "goal 150 ms" in text and "baseline (32x24" in text
    result = json.loads(out.read_text())
    assert set(result["stages_ms"]) == {
        "merge", "render ids (compiled, 2 views)", "labels + depth/normal maps", "export: write_artifacts",
    }  # fmt: skip
    assert result["planes"] >= 10 and result["baseline"]["agreement"] > 0.99
    assert all(v["wall"] > 0 for v in result["stages_ms"].values())
