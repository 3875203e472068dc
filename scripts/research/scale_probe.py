"""Is the scene's scale in the network's features? A linear probe (docs/model_tiny.md, "Sixth session")

For each pair (network size 256x192) it takes the mean-pooled encoder and decoder tokens of view 1 and the
network's own log median depth of view 1 (low-grid centres), and fits ridge regressions of the log
correction log(GT median) - log(pred median) on the training side only:

* `synthetic`: rooms of the training mix (real statistics, photo textures, clutter, close-ups), metric GT;
* `real train`: random crops of the packed real training split (plana3r_core.data.realpack), metric GT;

with the ridge weight chosen by leave-one-source-out error on the training side.  It then applies each fit
to the evaluation split and prints, per set: the median |log error| of the median depth and the slope of
log(pred) against log(GT) across pairs (1 = the scale follows the scene), before and after the correction.
A correction that helps on held-out scenes means the features hold the scale and the heads do not use it;
one that does not means the features lack it.

    .venv/bin/python scripts/research/scale_probe.py --pack /work/runs/real-train.npz \
        --real-root ../shared/data/real \
        [--checkpoint WEIGHTS] [--synthetic 400] [--real 600] [--grid]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys

import numpy as np
import torch

W, H = 256, 192


def features(model, rgb: torch.Tensor, K: torch.Tensor, grid_pool: bool) -> tuple[np.ndarray, float]:
    """rgb [2, 3, H, W] in [0, 1], K [2, 3, 3] network pixels -> (pooled tokens of view 1, log pred
    median); grid_pool: the quadrant means and the depth map's spread as well."""
    img = rgb[None].float() * 2 - 1
    with torch.inference_mode():
        f1, p1, grid = model.encode(img[:, 0])
        f2, p2, _ = model.encode(img[:, 1])
        d1, d2 = model.decode(f1, p1, f2, p2)
        out = model.predict(d1, d2, grid, K1=K[None, 0].float(), K2=K[None, 1].float(), with_primitives=False)
    z = out["views"][0]["low"]["depth"][0]
    parts = [f1[0].mean(0), f1[0].std(0), d1[0].mean(0), d1[0].std(0)]
    if grid_pool:  # where things are, too: the means of the image's 2 x 2 quadrants, and the depth's shape
        h, w = grid
        for t in (f1[0], d1[0]):
            q = t.reshape(h, w, -1)
            parts += [q[: h // 2, : w // 2].mean((0, 1)), q[: h // 2, w // 2 :].mean((0, 1)),
                      q[h // 2 :, : w // 2].mean((0, 1)), q[h // 2 :, w // 2 :].mean((0, 1))]  # fmt: skip
        spread = torch.quantile(z.log().reshape(-1), torch.tensor([0.1, 0.25, 0.75, 0.9]))
        parts.append(spread - z.median().log())
    return torch.cat(parts).numpy(), float(torch.log(z.median()))


def row(model, rgb, K, depth, grid_pool: bool) -> tuple[np.ndarray, float, float] | None:
    gt = depth[0]
    ok = (gt > 0.1) & (gt < 10)
    if ok.sum() < 500:
        return None
    feat, logp = features(model, rgb, K, grid_pool)
    return feat, logp, float(torch.log(gt[ok].median()))


def ridge_fit(X: np.ndarray, y: np.ndarray, lam: float):
    mu, sd = X.mean(0), X.std(0) + 1e-6
    Z = (X - mu) / sd
    b0 = y.mean()
    w = np.linalg.solve(Z.T @ Z + lam * len(y) * np.eye(Z.shape[1]), Z.T @ (y - b0))
    return lambda Xn: b0 + ((Xn - mu) / sd) @ w


def choose_lambda(X, y, groups) -> float:
    best = None
    for lam in (1e-3, 1e-2, 1e-1, 1.0, 10.0, 100.0):
        errs = []
        for g in np.unique(groups):
            tr, te = groups != g, groups == g
            f = ridge_fit(X[tr], y[tr], lam)
            errs.append(np.median(np.abs(f(X[te]) - y[te])))
        e = float(np.mean(errs))
        if best is None or e < best[0]:
            best = (e, lam)
    return best[1]


def summary(logp: np.ndarray, logg: np.ndarray) -> str:
    slope = np.polyfit(logg, logp, 1)[0]
    return f"{np.median(np.abs(logp - logg)):.3f} / {slope:.2f}"


def main(argv: list[str] | None = None) -> int:
    from bench.machine import header_line
    from plana3r_core.data import generate_pair
    from plana3r_core.data.prepare import resize_crop_to
    from plana3r_core.data.realpack import PackedReal
    from plana3r_core.data.synthetic import TRAIN_SEED_LIMIT, real_statistics_config
    from plana3r_core.evaluation.pairs import resolve
    from plana3r_core.model import load_model

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pack", required=True, help="packed real training split (.npz)")
    ap.add_argument("--real-root", required=True, help="../shared/data/real (its evaluation split is used)")
    ap.add_argument("--checkpoint", default=None)
    ap.add_argument("--synthetic", type=int, default=400, help="synthetic training-mix pairs")
    ap.add_argument("--real", type=int, default=600, help="real training crops")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--grid", action="store_true",
                    help="also the tokens' means over the image's 2 x 2 quadrants (layout) and the spread of "
                    "the predicted log depth (1924 features instead of 640)")  # fmt: skip
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    model = load_model("tiny", checkpoint=a.checkpoint).eval()
    out = sys.stdout
    out.write(f"# {header_line()} | threads {a.threads} | {a.checkpoint or 'shipped tiny'}\n")

    train: dict[str, list] = {"synthetic": [], "real": []}
    groups: dict[str, list] = {"synthetic": [], "real": []}
    cfg = dataclasses.replace(real_statistics_config(W, H), photo_textures=a.pack, clutter_count=(2, 8),
                              tabletop_count=(2, 6))  # fmt: skip
    cfg = dataclasses.replace(cfg, camera=dataclasses.replace(cfg.camera, close_prob=0.3))
    for i in range(a.synthetic):
        s = generate_pair(TRAIN_SEED_LIMIT - 1 - i, cfg)  # training-range seeds no run has drawn yet
        if (r := row(model, s["rgb"], s["K"], s["depth"], a.grid)) is not None:
            train["synthetic"].append(r)
            groups["synthetic"].append(i % 4)
    pack = PackedReal(a.pack, W, H)
    for i in range(a.real):
        s = pack.sample([0x5CA1E, i])
        item = -1 - int(s["seed"])
        if (r := row(model, s["rgb"], s["K"], s["depth"], a.grid)) is not None:
            train["real"].append(r)
            groups["real"].append(int(pack.item_source[item]))
    evals = {}
    for ps in resolve(f"split:{a.real_root}", max_pairs=80):
        rows = []
        for pair in ps:
            if pair.depth[0] is None:
                continue
            views = [resize_crop_to(im, d, k, W, H) for im, d, k in zip(pair.images, pair.depth, pair.K,
                                                                      strict=True)]  # fmt: skip
            rgb = torch.stack([v[0] for v in views])
            depth = torch.stack([v[1] if v[1] is not None else torch.zeros(H, W) for v in views])
            K = torch.stack([torch.as_tensor(v[2]) for v in views])
            if (r := row(model, rgb, K, depth, a.grid)) is not None:
                rows.append(r)
        evals[ps.name] = rows

    def arrays(rows):
        X = np.stack([r[0] for r in rows])
        return X, np.array([r[1] for r in rows]), np.array([r[2] for r in rows])

    fits = {}
    for name in ("synthetic", "real", "synthetic+real"):
        parts = name.split("+")
        rows = [r for p in parts for r in train[p]]
        g = np.concatenate([np.array(groups[p]) + 100 * k for k, p in enumerate(parts)])
        X, lp, lg = arrays(rows)
        lam = choose_lambda(X, lg - lp, g)
        fits[name] = (ridge_fit(X, lg - lp, lam), lam)
    out.write("| set | pairs | network | + probe on synthetic | + probe on real train | + probe on both |\n")
    out.write("|---|---:|---|---|---|---|\n")
    sets = {f"train: {k}": v for k, v in train.items()} | evals
    for name, rows in sets.items():
        X, lp, lg = arrays(rows)
        cells = [summary(lp, lg)] + [summary(lp + f(X), lg) for f, _ in fits.values()]
        out.write(f"| {name} | {len(rows)} | " + " | ".join(cells) + " |\n")
    lams = ", ".join(f"{k} {lam:g}" for k, (_, lam) in fits.items())
    out.write("(cells: median |log error| of view 1's median depth / slope of log pred on log GT; "
              f"ridge weights {lams}; train rows are in-sample)\n")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
