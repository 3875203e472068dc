"""`plana3r bench render` runs both backends and prints its table (a tiny configuration; timings are not
asserted, only that every number is there and positive)."""

from __future__ import annotations

import json

from plana3r_cli.main import main


def test_bench_render_small(tmp_path, capsys) -> None:
    out = tmp_path / "render.json"
    size = ["--primitives", "40", "90", "--height", "96", "--width", "128"]
    rc = main(["bench", "render", *size, "--repeats", "2", "--reference-repeats", "1", "--json", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "renderer bench: 128x96, device cpu" in text and "native extension:" in text
    rows = [line for line in text.splitlines() if line.split("|")[0].strip() in ("40", "90")]
    assert len(rows) == 2 and all(line.count("x |") == 2 for line in rows)  # two speed-up columns
    cases = json.loads(out.read_text())["cases"]
    assert [c["primitives"] for c in cases] == [40, 90]
    keys = ("reference_fwd_ms", "compiled_fwd_ms", "reference_fwd_bwd_ms", "compiled_fwd_bwd_ms")
    assert all(c[k] > 0 for c in cases for k in keys)
