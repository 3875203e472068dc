"""The generated parts of docs/quality.md and the README, from one `plana3r eval --json` file.

    python scripts/quality_tables.py --store eval.json          # keep the run's summaries (no per-pair rows)
    python scripts/quality_tables.py --write                    # rewrite the generated blocks
    python scripts/quality_tables.py --check                    # exit 1 when a block differs (tests do this)

Three blocks, each between `<!-- generated: NAME (scripts/quality_tables.py) -->` and `<!-- end: NAME -->`:

* `shipped` (docs/quality.md, "The product as shipped"): one table per real set, as `plana3r eval` prints
  it (`format_pose_table`), from the eval JSON of the product as shipped (`SHIPPED`);
* `readme` (README.md, "How good is it"): one row per set from the same JSON, naming its run;
* `runs` (docs/quality.md): every file of docs/runs/ with its first heading, newest first.

So the README and docs/quality.md cannot disagree: both come from the committed JSON.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
RUNS = REPO / "docs" / "runs"
SHIPPED = RUNS / "data" / "2026-12-25-shipped.json"  # the eval JSON of the product as shipped
SHIPPED_RUN = ("Run 11, 2026-12-25: the product as shipped", "docs/quality.md")
QUALITY = REPO / "docs" / "quality.md"
README = REPO / "README.md"

LABELS = {  # README names of the real sets
    "demon_tum_rgbd": "DeMoN / TUM desks and offices",
    "hololens_dvmvs": "HoloLens room, frames ≥ 100",
    "tum_fr1_pairs_lucassheng": "TUM fr1 desk",
    "tum_fr3_long_office": "TUM fr3 office, a training-split scene",
}
MODEL, WITH_BASELINE = "model (scale hint: none)", "model (scale hint: baseline)"
CLASSICAL, NO_MOTION = "SIFT + essential (RANSAC)", "identity + median depth"


def store(src: Path, dst: Path) -> None:
    """The eval JSON without its per-pair rows (the summaries the tables read: a few kB)."""
    doc = json.loads(src.read_text())
    doc["sets"] = [{k: v for k, v in s.items() if k != "per_pair"} for s in doc["sets"]]
    dst.parent.mkdir(parents=True, exist_ok=True)
    dst.write_text(json.dumps(doc, indent=1, ensure_ascii=False) + "\n")


def shipped_tables(doc: dict) -> str:
    from plana3r_core.evaluation.evaluate import format_pose_table

    return "\n\n".join(format_pose_table(s) for s in doc["sets"])


def _num(x, nd: int, unit: str = "") -> str:
    return "—" if x is None else f"{x:.{nd}f}{unit}"


def readme_table(doc: dict) -> str:
    run, path = SHIPPED_RUN
    columns = [
        "set (pairs)",
        "rotation median",
        "direction median",
        "metric translation error, network scale",
        "... with the true baseline given",
        "view-1 depth AbsRel",
        "no motion: translation error",
        "classical SIFT + essential: rotation / direction",
    ]
    rows = []
    for s in doc["sets"]:
        m = s["methods"]
        pose = m[MODEL].get("pose", {})
        hint = m.get(WITH_BASELINE, {}).get("pose", {})
        still = m.get(NO_MOTION, {}).get("pose", {})
        classical = m.get(CLASSICAL, {}).get("pose", {})
        rows.append(
            [
                f"{LABELS.get(s['name'], s['name'])} ({s['pairs']})",
                _num(pose.get("rotation_median_deg"), 2, "°"),
                _num(pose.get("translation_angle_median_deg"), 1, "°"),
                _num(pose.get("translation_median_m"), 3, " m"),
                _num(hint.get("translation_median_m"), 3, " m"),
                _num(m[MODEL].get("depth_view1", {}).get("abs_rel"), 2),
                _num(still.get("translation_median_m"), 3, " m"),
                f"{_num(classical.get('rotation_median_deg'), 2, '°')} / "
                f"{_num(classical.get('translation_angle_median_deg'), 1, '°')}",
            ]
        )
    lines = [f"Every number of this table: {run} ({path}), made by", "`scripts/quality_tables.py` from"]
    lines[-1] += f" `{SHIPPED.relative_to(REPO)}`."
    lines += ["", "| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    return "\n".join(lines + ["| " + " | ".join(row) + " |" for row in rows])


def runs_index(runs: Path = RUNS) -> str:
    rows = []
    for path in sorted(runs.glob("*.md"), reverse=True):
        title = next(
            (ln[2:].strip() for ln in path.read_text().splitlines() if ln.startswith("# ")), path.stem
        )
        rows.append(f"- [{path.name}](runs/{path.name}): {title}")
    return "\n".join(rows)


def blocks(doc: dict) -> dict[Path, dict[str, str]]:
    return {
        QUALITY: {"shipped": shipped_tables(doc), "runs": runs_index()},
        README: {"readme": readme_table(doc)},
    }


def _pattern(name: str) -> re.Pattern:
    return re.compile(
        rf"(<!-- generated: {name} \(scripts/quality_tables\.py\) -->\n)(.*?)(<!-- end: {name} -->)", re.S
    )


def current(text: str, name: str) -> str | None:
    """The block NAME of a file's text (None: no such block)."""
    m = _pattern(name).search(text)
    return None if m is None else m.group(2).removesuffix("\n")


def replaced(text: str, name: str, body: str) -> str:
    if current(text, name) is None:
        raise ValueError(f"no generated block {name!r}")
    return _pattern(name).sub(lambda m: m.group(1) + body + "\n" + m.group(3), text, count=1)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path, default=SHIPPED, help="the eval JSON (default: the shipped run's)")
    ap.add_argument("--store", type=Path, help="copy this eval JSON's summaries to --json first")
    ap.add_argument("--write", action="store_true", help="rewrite the generated blocks")
    ap.add_argument("--check", action="store_true", help="exit 1 when a generated block differs")
    a = ap.parse_args(argv)
    if a.store:
        store(a.store, a.json)
    doc = json.loads(a.json.read_text())
    stale = []
    for path, wanted in blocks(doc).items():
        text = path.read_text()
        new = text
        for name, body in wanted.items():
            new = replaced(new, name, body)
            if current(text, name) != body:
                stale.append(f"{path.relative_to(REPO)}: {name}")
        if a.write and new != text:
            path.write_text(new)
    if not a.write and not a.check:
        for wanted in blocks(doc).values():
            for name, body in wanted.items():
                sys.stdout.write(f"<!-- {name} -->\n{body}\n\n")
    if a.check and stale:
        sys.stderr.write(
            "stale generated blocks (run scripts/quality_tables.py --write): " + ", ".join(stale)
        )
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
