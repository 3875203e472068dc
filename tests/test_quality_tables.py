"""docs/quality.md's "The product as shipped" tables, its list of docs/runs/ and the README's "How good is it"
table equal what scripts/quality_tables.py regenerates from the committed eval JSON (so they cannot
disagree), and the check goes red on a stale table or an unlisted run file."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def qt():
    spec = importlib.util.spec_from_file_location("quality_tables", REPO / "scripts" / "quality_tables.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_committed_tables_equal_the_regenerated_ones(qt) -> None:
    doc = json.loads(qt.SHIPPED.read_text())
    assert {s["name"] for s in doc["sets"]} >= {"demon_tum_rgbd", "hololens_dvmvs"}
    for path, wanted in qt.blocks(doc).items():
        text = path.read_text()
        for name, body in wanted.items():
            assert qt.current(text, name) == body, (
                f"{path.name}: block {name!r} is stale: run {qt.__file__} --write"
            )
    assert qt.main(["--check"]) == 0


def test_quality_md_opens_with_the_product_as_shipped(qt) -> None:
    text = qt.QUALITY.read_text()
    headings = [ln for ln in text.splitlines() if ln.startswith("## ")]
    assert headings[0] == "## The product as shipped"
    first_table = text.index("| method |")
    assert text.index("<!-- generated: shipped") < first_table < text.index("<!-- end: shipped -->")
    assert "plana3r eval --data" in text[: text.index("<!-- generated: shipped")]  # the command that makes it


def test_every_run_file_is_listed(qt) -> None:
    listed = qt.current(qt.QUALITY.read_text(), "runs")
    files = sorted(p.name for p in qt.RUNS.glob("*.md"))
    assert len(files) >= 6
    missing = [f for f in files if f"(runs/{f})" not in listed]
    assert not missing, (
        f"docs/runs files not listed in docs/quality.md: {missing} (scripts/quality_tables.py --write)"
    )


def test_the_check_is_red_on_a_stale_number_and_an_unlisted_run(qt, tmp_path: Path) -> None:
    doc = json.loads(qt.SHIPPED.read_text())
    readme = qt.current(qt.README.read_text(), "readme")
    pose = doc["sets"][0]["methods"][qt.MODEL]["pose"]
    pose["rotation_median_deg"] += 1.0  # a number changed in the eval JSON: the README's row changes with it
    changed = qt.readme_table(doc)
    assert changed != readme
    assert f"{pose['rotation_median_deg']:.2f}°" in changed.splitlines()[5]
    runs = tmp_path / "runs"
    runs.mkdir()
    (runs / "2026-12-25-new.md").write_text("# Run 11, 2026-12-25: something new\n")
    assert (
        qt.runs_index(runs)
        == "- [2026-12-25-new.md](runs/2026-12-25-new.md): Run 11, 2026-12-25: something new"
    )
