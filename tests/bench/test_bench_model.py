"""`plana3r bench model` runs and writes the pinned JSON layout (a smoke test; timings are not asserted)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from PIL import Image

from plana3r_cli.main import main


def test_bench_model_json(tmp_path: Path) -> None:
    folder = tmp_path / "pair"
    (folder / "rgb").mkdir(parents=True)
    rng = np.random.default_rng(0)
    for i in range(2):
        Image.fromarray(rng.integers(0, 256, (96, 128, 3), dtype=np.uint8)).save(folder / "rgb" / f"{i}.png")
    np.savetxt(folder / "intrinsics.txt", [[110.0, 0, 64], [0, 110.0, 48], [0, 0, 1]])
    out = tmp_path / "bench.json"
    rc = main(["bench", "model", "--models", "tiny", "--variants", "eager,sdpa-math", "--repeats", "1",
               "--render-backend", "compiled", "--images", str(folder), "--json", str(out)])  # fmt: skip
    assert rc == 0
    data = json.loads(out.read_text())
    assert [(m["name"], m["variant"]) for m in data["models"]] == [("tiny", "eager"), ("tiny", "sdpa-math")]
    assert data["machine"]["cpu_model"] and isinstance(data["machine"]["isa_flags"], list)
    dev = data["models"][1]["deviation"]  # the same fp32 math through another attention kernel
    assert dev["depth_rel_median"] < 1e-4 and dev["rotation_deg"] < 0.01
    for m in data["models"]:
        assert set(m["stages_ms"]) == {"preprocess", "encoder", "decoder", "heads", "hppa", "render"}
        assert m["total_ms"] > 0 and all(v >= 0 for v in m["stages_ms"].values())
        assert (
            2 * 192 <= m["primitives"] <= 2 * 768
        )  # 128x96 is enlarged to 256x192: 12x16 low cells per view


def test_default_pair_is_looked_for_beside_the_checkout(monkeypatch) -> None:
    """Without --images the bench uses the shared DeMoN pair (two real photos: the two-view stage then runs
    on matches); after bench/ moved to the top level the path pointed one folder too high and the bench
    silently fell back to noise images, which never match."""
    from bench.model import SHARED_ENV, shared_root

    repo = Path(__file__).resolve().parents[2]
    monkeypatch.delenv(SHARED_ENV, raising=False)
    assert shared_root() == repo.parent / "shared"
    monkeypatch.setenv(SHARED_ENV, "/elsewhere")
    assert shared_root() == Path("/elsewhere")
