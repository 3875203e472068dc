"""Today's two-view pose (git `main`'s plana3r_core/twoview/pose.py: OpenCV MAGSAC + recoverPose + scipy
Sampson refinement + hand-written degeneracy rules) against the product's (COLMAP's estimators through
pycolmap), with the classical baseline, in one run over the real sets.

The old estimator is NOT a product path: it is read from git
(`git show 163140c:plana3r_core/twoview/pose.py`, the last commit with it)
into a temporary module and patched into `twoview.stage` for its rows only. Everything else (matching,
scale, the network, `plana3r eval`'s pair selection and metrics) is the product's.

    nice -n 10 python scripts/research/twoview_pose_compare.py --data split:../shared/data/real \
        --data ../shared/data/real/tum_fr3_long_office --max-pairs 30 --threads 1 --json /tmp/pose.json

Variants (rows): `today` (main's pose.py), `colmap` (the product), `colmap, no parallax rule`
(MIN_PARALLAX_PX = 0: the degeneracy from COLMAP's configuration alone), then the baselines. All in
`pose=auto` without refinement (the refinement does not change the pose). `--variants` picks rows.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))


def _main_pose_module(ref: str):
    src = subprocess.run(["git", "-C", str(REPO), "show", f"{ref}:plana3r_core/twoview/pose.py"],
                         capture_output=True, text=True, check=True).stdout  # fmt: skip
    path = Path(tempfile.mkdtemp()) / "pose_main.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location("pose_main", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["pose_main"] = mod  # dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


class _Timer:
    def __init__(self, fn):
        self.fn, self.seconds, self.calls, self.sources = fn, 0.0, 0, {}

    def __call__(self, *a, **k):
        t0 = time.perf_counter()
        out = self.fn(*a, **k)
        self.seconds += time.perf_counter() - t0
        self.calls += 1
        key = out.source + (f" ({out.config})" if getattr(out, "config", None) else "")
        self.sources[key] = self.sources.get(key, 0) + 1
        return out


@contextmanager
def _variant(name: str, old):
    from plana3r_core.twoview import pose, stage

    saved = (stage.estimate_pose, pose.MIN_PARALLAX_PX)
    fn = old.estimate_pose if name == "today" else pose.estimate_pose
    if name == "colmap, no parallax rule":
        pose.MIN_PARALLAX_PX = 0.0
    timer = _Timer(fn)
    stage.estimate_pose = timer
    try:
        yield timer
    finally:
        stage.estimate_pose, pose.MIN_PARALLAX_PX = saved


def _row(name: str, s: dict, extra: str = "") -> str:
    p = s["pose"]
    f = lambda k, nd=2: "—" if k not in p or p[k] != p[k] else f"{p[k]:.{nd}f}"  # noqa: E731
    cells = [
        f("rotation_median_deg"), f("rotation_mean_deg"), f("translation_angle_median_deg", 1),
        f("translation_angle_mean_deg", 1), f("translation_median_m", 3), f("translation_mean_m", 3),
    ]  # fmt: skip
    return f"| {name} | {' | '.join(cells)} | {s['failures']} | {extra} |"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", action="append", required=True)
    ap.add_argument("--max-pairs", type=int, default=30)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--model", default="tiny")
    ap.add_argument(
        "--ref", default="163140c", help="git ref of the OpenCV + scipy pose.py (its last commit)"
    )
    ap.add_argument("--variants", default="today,colmap,colmap, no parallax rule".replace(", ", "|"))
    ap.add_argument("--sets", help="comma-separated set names to keep (default: all of --data)")
    ap.add_argument("--json")
    args = ap.parse_args()

    import torch

    from plana3r_core.data.cameras import CameraConfig
    from plana3r_core.data.synthetic import SyntheticConfig
    from plana3r_core.evaluation.evaluate import CLASSICAL, TRIVIAL, evaluate_set
    from plana3r_core.evaluation.pairs import resolve
    from plana3r_core.model import get_config, load_model

    torch.set_num_threads(args.threads)
    variants = [v.replace("|", ", ") for v in args.variants.split(",")]
    old = _main_pose_module(args.ref)
    cfg = get_config(args.model)
    syn = SyntheticConfig(camera=CameraConfig(width=cfg.long_side, height=cfg.long_side * 3 // 4))
    sets = [s for spec in args.data for s in resolve(spec, syn, args.max_pairs, 0)]
    if args.sets:
        sets = [s for s in sets if s.name in args.sets.split(",")]
    model = load_model(args.model)
    doc = {"variants": variants, "sets": []}
    header = (
        "| method | rot. median (°) | rot. mean (°) | dir. median (°) | dir. mean (°) "
        "| metric transl. median (m) | metric transl. mean (m) | failures | pose sources; pose ms/pair |\n"
        + "|---" * 9
        + "|"
    )
    for s in sets:
        lines = [f"**{s.name}** ({len(s)} pairs)", "", header]
        out = {"name": s.name, "pairs": len(s), "rows": {}}
        for i, v in enumerate(variants):
            with _variant(v, old) as timer:
                r = evaluate_set(model, s, with_baselines=(i == len(variants) - 1), modes=[("auto", False)])
            summ = next(iter(m for k, m in r["methods"].items() if k.startswith("model")))
            ms = 1e3 * timer.seconds / max(timer.calls, 1)
            src = ", ".join(f"{k} {n}" for k, n in sorted(timer.sources.items()))
            lines.append(_row(v, summ, f"{src}; {ms:.1f} ms"))
            key = "model (pose=auto, no refine)"
            per_pair = [{"pair": row["pair"], **row.get(key, {})} for row in r["per_pair"]]
            out["rows"][v] = {"summary": summ, "pose_ms": ms, "sources": timer.sources, "per_pair": per_pair}
            if i == len(variants) - 1:
                for b in (CLASSICAL, TRIVIAL):
                    lines.append(
                        _row(b, r["methods"][b], f"{1e3 * r['methods'][b]['seconds_per_pair']:.0f} ms")
                    )
                    out["rows"][b] = {"summary": r["methods"][b]}
            sys.stderr.write(lines[-1] + "\n")
        sys.stdout.write("\n".join(lines) + "\n\n")
        sys.stdout.flush()
        doc["sets"].append(out)
        if args.json:
            Path(args.json).write_text(json.dumps(doc, indent=1, default=float) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
