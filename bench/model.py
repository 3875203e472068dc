"""`plana3r bench model`: per-stage CPU (or GPU) timings of the model and pipeline for one image pair.

Stages: preprocess (resize/crop/normalise both images), encoder (both images, one batch), decoder (both
cross-attention decoders), heads (upsampler, plane/pose heads, centres), hppa (boundary mask + selection),
render (each view's primitives at the uploaded resolution).  Each model is run in several variants, measured
in the same process so the ratios are comparable:

    eager          fp32, SDPA attention (the default inference path; the baseline of the ratio column)
    sdpa-math      attention forced to SDPA's unfused math kernel (what plain q @ k^T -> softmax -> @ v costs)
    channels-last  images and convolution weights in channels-last memory format
    compile        torch.compile of the encoder and decoder
    bf16           encoder + decoder under bfloat16 autocast (heads and geometry stay fp32)
    int8           dynamic int8 quantization of the encoder + decoder linear layers (fbgemm; CPU only)
    threads-1      eager with torch.set_num_threads(1)
    pipeline       `pipeline.reconstruct` end to end with the default options (two-view stage: match, pose,
                   scale, refine; merge / segment when the planes module exists)
    pipeline-network  the same with pose=network, refine off (network-only: the baseline of the two-view
                   stage's cost, printed in a second table with the stage's rows and the 1.5 s goal)

`--steps` prints, for each pipeline variant, every step's median over the repeats on the same pair: the
pipeline's own `timings_ms` (wall ms: match, pose, scale, refine, merge, segment, ...) against the per-step
budget of the 0.8 s goal (`STEP_BUDGET_MS`), and the process CPU ms of each pipeline step function (all
threads, OpenCV's too: on a shared machine CPU time moves much less with the load than wall time does).

Every variant's outputs are compared with the eager (fp32) run of the same model and weights in the same
process: `deviation` = median / p95 relative depth difference (low-level depth maps of both views), median /
p95 normal angle in degrees, relative-pose rotation angle (degrees) and translation difference (relative
to the fp32 translation's length).

JSON (`--json FILE`): {"machine": {...}, "models": [{"name", "variant", "total_ms", "stages_ms": {...},
"threads", "deviation": {...}}], ...}.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import statistics
import time
from collections.abc import Callable
from pathlib import Path

VARIANTS = (
    "eager",
    "sdpa-math",
    "channels-last",
    "compile",
    "bf16",
    "int8",
    "threads-1",
    "pipeline",
    "pipeline-network",
)
TWOVIEW_STAGES = ("match", "pose", "scale", "refine")
TWOVIEW_GOAL_S = 1.5  # the two-view stage may add at most this per 640x480 pair (tiny, 2 cores)
STAGES = ("preprocess", "encoder", "decoder", "heads", "hppa", "render")
PIPELINE_GOAL_MS = 800.0  # the tiny pipeline per 640x480 pair, K given (docs/benchmarks.md, "Run 11")
# The goal split over the pipeline's steps (timings_ms keys, pipeline order; ms per 640x480 pair, K given, on
# the 2-core box; docs/benchmarks.md "Run 11").  "gravity" and "snap" are reserved for the room stage's steps
# being added (LSD lines, tens of ms); "refine" is 0 because the refinement is an option (it adds ~280 ms).
STEP_BUDGET_MS = {
    "focal": 0.0, "preprocess": 15.0, "encode": 70.0, "decode": 40.0, "heads": 20.0, "match": 260.0,
    "pose": 40.0, "scale": 20.0, "refine": 0.0, "gravity": 40.0, "snap": 10.0, "render": 40.0,
    "merge": 80.0, "segment": 40.0,
}  # fmt: skip
# The pipeline's step functions whose CPU time --steps reports (those the checkout has), in order.
STEP_FUNCTIONS = ("_focal", "_preprocess", "_encode", "_decode", "_heads", "_twoview", "_bundle",
                  "_floor_scale", "_scale", "_shape", "_refine", "_gravity", "_snap", "_render",
                  "build_planes")  # fmt: skip


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--models", default="tiny,plana3r-v1", help="comma-separated model names")
    parser.add_argument("--variants", default=",".join(VARIANTS), help=f"comma-separated, from {VARIANTS}")
    parser.add_argument("--repeats", type=int, default=3, help="timed runs per variant (median is reported)")
    parser.add_argument("--repeats-large", type=int, default=1, help="timed runs for plana3r-v1/v2")
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's choice)")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--render-backend", default=None, choices=[None, "compiled", "reference"])
    parser.add_argument("--images", type=Path, default=None, help="folder with two images + intrinsics.txt")
    parser.add_argument("--json", type=Path, default=None, help="write the results as JSON")
    parser.add_argument(
        "--steps",
        action="store_true",
        help="pipeline variants: every step's median (wall, against its budget) and CPU ms per step",
    )


SHARED_ENV = "PLANA3R_SHARED"  # where the team's shared data sets are (default: beside the checkout)


def shared_root() -> Path:
    """The team's shared folder: $SHARED_ENV, else `shared/` beside the repository checkout."""
    import os

    repo = Path(__file__).resolve().parents[1]  # bench/model.py -> the repository root
    return Path(os.environ.get(SHARED_ENV) or repo.parent / "shared")


def _load_pair(folder: Path | None):
    import numpy as np

    from plana3r_core.inputs.photo import load_image

    if folder is None:
        folder = shared_root() / "data" / "real" / "demon_tum_rgbd" / "pair_00001"
    if folder.is_dir():
        files = sorted(p for p in (folder / "rgb").iterdir() if p.suffix.lower() in (".png", ".jpg", ".jpeg"))
        return [load_image(p) for p in files[:2]], np.loadtxt(folder / "intrinsics.txt"), str(folder)
    rng = np.random.default_rng(0)  # no data here: a textured synthetic 640x480 pair
    ims = [rng.integers(0, 256, (480, 640, 3), dtype=np.uint8) for _ in range(2)]
    return ims, np.array([[570.0, 0, 320], [0, 570.0, 240], [0, 0, 1]]), "synthetic 640x480"


def _sync(device) -> None:
    import torch

    if device.type == "cuda":
        torch.cuda.synchronize(device)


class _Timer:
    def __init__(self, device) -> None:
        self.device = device
        self.ms: dict[str, float] = {}

    @contextlib.contextmanager
    def __call__(self, name: str):
        _sync(self.device)
        t0 = time.perf_counter()
        yield
        _sync(self.device)
        self.ms[name] = self.ms.get(name, 0.0) + (time.perf_counter() - t0) * 1e3


def _one_pair(model, images, K, variant: str, render_backend, encode: Callable, decode: Callable) -> dict:
    import torch

    from plana3r_core.inputs.preprocess import prepare_image
    from plana3r_core.model.hppa import boundary_mask, select_primitives
    from plana3r_core.render import render_primitives

    cfg = model.config
    device = next(model.parameters()).device
    timer = _Timer(device)
    amp = torch.autocast(device.type, dtype=torch.bfloat16) if variant == "bf16" else contextlib.nullcontext()
    attn = contextlib.nullcontext()
    if variant == "sdpa-math":
        from torch.nn.attention import SDPBackend, sdpa_kernel

        attn = sdpa_kernel([SDPBackend.MATH])
    with torch.inference_mode(), attn:
        with timer("preprocess"):
            prepared = [prepare_image(im, cfg.long_side, cfg.patch_size) for im in images]
            imgs = torch.stack([t for t, _ in prepared]).to(device)
            K_net = torch.stack([torch.from_numpy(g.intrinsics_to_network(K)).float() for _, g in prepared])
            K_net = K_net.to(device)
            if variant == "channels-last":
                imgs = imgs.contiguous(memory_format=torch.channels_last)
        with timer("encoder"), amp:
            f, pos, grid = encode(imgs)
        with timer("decoder"), amp:
            d1, d2 = decode(f[:1], pos[:1], f[1:], pos[1:])
        with timer("heads"):
            out = model.predict(
                d1.float(), d2.float(), grid, None, K_net[:1], K_net[1:], with_primitives=False
            )
        with timer("hppa"):
            prims = []
            for v, view in enumerate(out["views"]):
                mask = boundary_mask(view["low"]["normal_cam"])
                lo = {k: view["low"][k][0] for k in ("center", "quat", "radii")}
                hi = {k: view["high"][k][0] for k in ("center", "quat", "radii")}
                prims.append(select_primitives(lo, hi, mask[0], view=v))
        with timer("render"):
            T = out["pose"]["T_1_from_2"][0]
            Ts = [torch.eye(4, device=device), torch.linalg.inv(T)]
            Kt = torch.from_numpy(K).float().to(device)
            for p, T_cam in zip(prims, Ts, strict=True):
                r = render_primitives(p.centers, p.quats, p.radii, Kt, T_cam, images[0].shape[0],
                                      images[0].shape[1], backend=render_backend)  # fmt: skip
                r.depth.sum().item()
    views = [v["low"] for v in out["views"]]
    outputs = {
        "depth": torch.cat([v["depth"].reshape(-1) for v in views]).float(),
        "normal": torch.cat([_rows3(v["normal_cam"]) for v in views]).float(),
        "T": out["pose"]["T_1_from_2"][0].float(),
    }
    return {"stages_ms": timer.ms, "primitives": sum(len(p) for p in prims), "outputs": outputs}


def _rows3(t):
    """[..., 3] rows of a normal map given channels-last or channels-first ([B, 3, h, w])."""
    return (t if t.shape[-1] == 3 else t.movedim(-3, -1)).reshape(-1, 3)


def _deviation(ref: dict, out: dict) -> dict:
    """How far a variant's outputs are from the fp32 run's (same weights, same inputs)."""
    import torch

    rel = ((out["depth"] - ref["depth"]).abs() / ref["depth"].abs().clamp_min(1e-6)).double()
    cos = torch.nn.functional.cosine_similarity(out["normal"], ref["normal"], dim=1).clamp(-1, 1)
    ang = torch.rad2deg(torch.acos(cos)).double()
    R = ref["T"][:3, :3].T @ out["T"][:3, :3]
    rot = torch.rad2deg(torch.acos(((torch.trace(R) - 1) / 2).clamp(-1, 1)))
    t_ref = ref["T"][:3, 3]
    return {
        "depth_rel_median": float(rel.median()),
        "depth_rel_p95": float(rel.quantile(0.95)),
        "normal_deg_median": float(ang.median()),
        "normal_deg_p95": float(ang.quantile(0.95)),
        "rotation_deg": float(rot),
        "translation_rel": float((out["T"][:3, 3] - t_ref).norm() / t_ref.norm().clamp_min(1e-9)),
    }


@contextlib.contextmanager
def _step_cpu_clock(cpu_ms: dict[str, float]):
    """The pipeline's step functions wrapped for the duration: process CPU ms per step into `cpu_ms`."""
    import functools

    from plana3r_core import pipeline

    saved = {n: getattr(pipeline, n) for n in STEP_FUNCTIONS if callable(getattr(pipeline, n, None))}

    def clocked(name: str, fn: Callable) -> Callable:
        @functools.wraps(fn)
        def call(*a, **kw):
            c0 = time.process_time()
            try:
                return fn(*a, **kw)
            finally:
                key = name.lstrip("_")
                cpu_ms[key] = cpu_ms.get(key, 0.0) + (time.process_time() - c0) * 1e3

        return call

    try:
        for n, fn in saved.items():
            setattr(pipeline, n, clocked(n, fn))
        yield
    finally:
        for n, fn in saved.items():
            setattr(pipeline, n, fn)


def _pipeline_pair(model, images, K, render_backend, network_only: bool = False) -> dict:
    from plana3r_core.options import ReconstructOptions
    from plana3r_core.pipeline import reconstruct

    opts = ReconstructOptions(model=model.config.name)
    if network_only:
        opts = opts.model_copy(update={"pose": "network", "refine": False})
    cpu_steps: dict[str, float] = {}
    c0, t0 = time.process_time(), time.perf_counter()
    with _step_cpu_clock(cpu_steps):
        recon = reconstruct(images, [K, K], model, opts, render_backend=render_backend)
    total, cpu = (time.perf_counter() - t0) * 1e3, (time.process_time() - c0) * 1e3
    stages = dict(recon.timings_ms)
    for k in TWOVIEW_STAGES:
        stages.setdefault(k, 0.0)
    tv = recon.views[1].extras.get("twoview", {})
    return {"stages_ms": stages, "total_ms": total, "cpu_ms": cpu, "step_cpu_ms": cpu_steps,
            "primitives": len(recon.primitives), "pose_source": tv.get("pose_source")}  # fmt: skip


def _measure(model, images, K, variant: str, repeats: int, render_backend, threads: int) -> dict:
    import torch

    prev_threads = torch.get_num_threads()
    torch.set_num_threads(1 if variant == "threads-1" else threads)
    encode, decode = model.encode, model.decode
    if variant == "int8":  # a quantized copy: the fp32 model stays as it is for the other variants
        import copy

        from plana3r_core.model.precision import apply_precision

        qmodel = apply_precision(copy.deepcopy(model), "int8")
        encode, decode = qmodel.encode, qmodel.decode
    try:
        if variant == "channels-last":
            model.to(memory_format=torch.channels_last)
        if variant == "compile":
            encode, decode = torch.compile(model.encode), torch.compile(model.decode)
        runs = []
        for i in range(repeats + 1):  # the first run warms up (and compiles)
            t0 = time.perf_counter()
            if variant in ("pipeline", "pipeline-network"):
                res = _pipeline_pair(model, images, K, render_backend, variant == "pipeline-network")
            else:
                res = _one_pair(model, images, K, variant, render_backend, encode, decode)
                res["total_ms"] = sum(res["stages_ms"].values())
            res["wall_ms"] = (time.perf_counter() - t0) * 1e3
            if i == 0:
                warmup_ms = res["wall_ms"]
            else:
                runs.append(res)
    finally:
        torch.set_num_threads(prev_threads)
        if variant == "channels-last":
            model.to(memory_format=torch.contiguous_format)
    stages = _medians([r["stages_ms"] for r in runs])
    extra = {}
    if "cpu_ms" in runs[0]:
        extra = {
            "cpu_ms": statistics.median(r["cpu_ms"] for r in runs),
            "step_cpu_ms": _medians([r["step_cpu_ms"] for r in runs]),
            "runs_ms": [round(r["total_ms"], 1) for r in runs],
        }
    return {
        **extra,
        "outputs": runs[-1].get("outputs"),
        "total_ms": statistics.median(r["total_ms"] for r in runs),
        "stages_ms": stages,
        "warmup_ms": warmup_ms,
        "primitives": runs[-1]["primitives"],
        "pose_source": runs[-1].get("pose_source"),
        "threads": 1 if variant == "threads-1" else threads,
    }


def _medians(rows: list[dict[str, float]]) -> dict[str, float]:
    """Per key, the median over the runs (a key missing from a run counts as 0 there), in first-seen order."""
    keys = list(dict.fromkeys(k for r in rows for k in r))
    return {k: statistics.median(r.get(k, 0.0) for r in rows) for k in keys}


def run(args: argparse.Namespace) -> int:
    import torch

    from bench.machine import header_line, machine_info
    from plana3r_core.model import build_model

    if args.threads:
        torch.set_num_threads(args.threads)
    threads = torch.get_num_threads()
    device = torch.device(args.device)
    variants = [v.strip() for v in args.variants.split(",") if v.strip()]
    bad = sorted(set(variants) - set(VARIANTS))
    if bad:
        raise SystemExit(f"unknown variants {bad}; choose from {VARIANTS}")
    images, K, source = _load_pair(args.images)
    h, w = images[0].shape[:2]
    machine = machine_info()
    print(header_line(machine))
    print(f"pair: {source} ({w}x{h}); device {device}; torch {torch.__version__}; threads {threads}")
    if source.startswith("synthetic"):  # the Run 11 trap: a checkout without ../shared timed noise images
        print(f"WARNING: no real pair (set {SHARED_ENV} or --images): random-noise images, on which matching "
              "fails, the pose is the network's and the refinement does not run; the pipeline rows are not "
              "the product's cost")  # fmt: skip
    results = []
    for name in [m.strip() for m in args.models.split(",") if m.strip()]:
        torch.manual_seed(0)
        model = build_model(name).to(device).eval()
        n_params = sum(p.numel() for p in model.parameters())
        repeats = args.repeats if name == "tiny" else args.repeats_large
        ref = None
        for variant in variants:
            res = _measure(model, images, K, variant, repeats, args.render_backend, threads)
            res.update(name=name, variant=variant, params_m=round(n_params / 1e6, 2))
            outputs = res.pop("outputs")
            if variant == "eager":
                ref = outputs
            if ref is not None and outputs is not None:
                res["deviation"] = _deviation(ref, outputs)
            results.append(res)
            print(f"  measured {name} / {variant}: {res['total_ms']:.0f} ms", flush=True)
        del model
    _print_table(results)
    _print_twoview(results)
    if args.steps:
        _print_steps(results)
    if args.json:
        payload = {
            "machine": machine,
            "models": results,
            "pair": source,
            "uploaded_size": [w, h],
            "device": str(device),
            "torch": torch.__version__,
            "threads": threads,
            "render_backend": args.render_backend or "compiled",
        }
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(payload, indent=2) + "\n")
    return 0


def _print_table(results: list[dict]) -> None:
    cols = ["preprocess", "encoder", "decoder", "heads", "hppa", "render"]
    print()
    print(f"| model | variant | thr | {' | '.join(cols)} | total ms | vs eager |")
    print("|" + "---|" * (len(cols) + 5))
    base = {r["name"]: r["total_ms"] for r in results if r["variant"] == "eager"}
    for r in results:
        s = r["stages_ms"]
        if r["variant"].startswith("pipeline"):  # the pipeline's own stage names
            cells = [
                s.get("preprocess"),
                s.get("encode"),
                s.get("decode"),
                s.get("heads"),
                None,
                s.get("render"),
            ]
            extra = {
                k: v for k, v in s.items() if k not in ("preprocess", "encode", "decode", "heads", "render")
            }
            note = " + " + ", ".join(f"{k} {v:.0f}" for k, v in extra.items()) if extra else ""
        else:
            cells, note = [s.get(c) for c in cols], ""
        txt = " | ".join("-" if c is None else f"{c:.1f}" for c in cells)
        ratio = f"{base[r['name']] / r['total_ms']:.2f}x" if r["name"] in base else "-"
        print(
            f"| {r['name']} | {r['variant']} | {r['threads']} | {txt} | {r['total_ms']:.0f}{note} | {ratio} |"
        )
    devs = [r for r in results if r.get("deviation") and r["variant"] != "eager"]
    if devs:
        print()
        print("| model | variant | depth rel. median | depth rel. p95 | normal deg median | normal deg p95 "
              "| rotation deg | translation rel. |")  # fmt: skip
        print("|" + "---|" * 8)
        for r in devs:
            d = r["deviation"]
            print(
                f"| {r['name']} | {r['variant']} | {d['depth_rel_median']:.2e} | {d['depth_rel_p95']:.2e} | "
                f"{d['normal_deg_median']:.3f} | {d['normal_deg_p95']:.3f} | {d['rotation_deg']:.3f} | "
                f"{d['translation_rel']:.2e} |"
            )


def _print_twoview(results: list[dict]) -> None:
    """The two-view stage's rows (median ms of match, pose, scale, refine) and what it adds per pair against
    network-only (pipeline-network) in the same run."""
    for name in dict.fromkeys(r["name"] for r in results):
        by = {r["variant"]: r for r in results if r["name"] == name}
        if "pipeline" not in by:
            continue
        s = by["pipeline"]["stages_ms"]
        print()
        print(f"two-view stage, {name} (pose source: {by['pipeline'].get('pose_source')}):")
        print("| step | ms |")
        print("|---|---|")
        for k in TWOVIEW_STAGES:
            print(f"| {k} | {s.get(k, 0.0):.0f} |")
        stage = sum(s.get(k, 0.0) for k in TWOVIEW_STAGES)
        print(f"| stage (sum) | {stage:.0f} |")
        if "pipeline-network" in by:
            base, full = by["pipeline-network"]["total_ms"], by["pipeline"]["total_ms"]
            added = (full - base) / 1e3
            verdict = "met" if added <= TWOVIEW_GOAL_S else "NOT met"
            print(f"| pipeline, network only | {base:.0f} |")
            print(f"| pipeline, default (two-view) | {full:.0f} |")
            print(f"| added per pair | {added * 1e3:.0f} ({verdict}: goal <= {TWOVIEW_GOAL_S} s) |")


def steps_rows(stages_ms: dict[str, float]) -> list[tuple[str, float, float | None]]:
    """(step, median ms, budget ms or None) in pipeline order: the budgeted steps first (a reserved step
    absent from this checkout shows 0 ms), then any other step the pipeline timed."""
    rows = [(k, stages_ms.get(k, 0.0), b) for k, b in STEP_BUDGET_MS.items()]
    rows += [(k, v, None) for k, v in stages_ms.items() if k not in STEP_BUDGET_MS]
    return rows


def _print_steps(results: list[dict]) -> None:
    """--steps: each pipeline variant's per-step medians, shares and budgets, then CPU ms per step."""
    for r in results:
        if not r["variant"].startswith("pipeline"):
            continue
        s, total = r["stages_ms"], r["total_ms"]
        print()
        runs, cpu_total = r.get("runs_ms", []), r.get("cpu_ms", float("nan"))
        print(f"steps, {r['name']} / {r['variant']} (median of {len(runs)} runs; total wall {total:.0f} ms, "
              f"CPU {cpu_total:.0f} ms; runs {runs}):")  # fmt: skip
        print("| step | median wall ms | share | budget ms |")
        print("|---|---:|---:|---:|")
        for k, v, b in steps_rows(s):
            budget = "-" if b is None else f"{b:.0f}"
            print(f"| {k} | {v:.1f} | {100 * v / total:.1f} % | {budget} |")
        rest = total - sum(s.values())
        print(f"| (outside the steps) | {rest:.1f} | {100 * rest / total:.1f} % | - |")
        verdict = "met" if total <= PIPELINE_GOAL_MS else "NOT met"
        print(f"| **total** | **{total:.0f}** | 100 % | {PIPELINE_GOAL_MS:.0f} ({verdict}) |")
        cpu = r.get("step_cpu_ms") or {}
        if cpu:
            print()
            print("| step function | median CPU ms |")
            print("|---|---:|")
            for k, v in cpu.items():
                print(f"| {k} | {v:.1f} |")
            print(f"| **reconstruct (process CPU)** | **{r['cpu_ms']:.0f}** |")
