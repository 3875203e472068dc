"""`plana3r bench service` end to end at a tiny size: private Redis, the API over HTTP, simulated workers;
every submission accepted, every job finished, the table and the JSON written (timings not asserted)."""

from __future__ import annotations

import json
import math

from plana3r_cli.main import main


def test_bench_service_small(tmp_path, capsys) -> None:
    out = tmp_path / "service.json"
    argv = ["bench", "service", "--submissions", "12", "--concurrency", "2", "--jobs", "4", "--workers", "1"]
    rc = main([*argv, "--api-processes", "1", "--json", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "GET /healthz (baseline)" in text and "service overhead" in text and "0 errors" in text
    r = json.loads(out.read_text())
    assert r["errors"] == 0 and r["submissions"] == 12 and r["jobs"] == 4
    assert r["submissions_per_s"] > 0 and r["api_processes"] == 1
    for key in ("healthz_ms", "submit_ms", "end_to_end_ms", "overhead_ms"):
        assert math.isfinite(r[key]["p50"]) and r[key]["p50"] > 0, key
    assert r["end_to_end_ms"]["p50"] >= r["worker_compute_ms"]["p50"]
