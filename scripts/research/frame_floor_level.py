"""How level is the real floor in the GLB a user downloads, in each export frame (options.frame)?

    OMP_NUM_THREADS=1 python scripts/research/frame_floor_level.py \
        --data ../shared/data/real/demon_tum_rgbd --data ../shared/data/real/hololens_dvmvs/000 --max-pairs 8

Per real pair (the evaluation pairs of `plana3r eval`'s --data specs; pairs whose view 1 shows no true floor
are skipped): the tiny model's reconstruction (shipped options), scene.glb written with frame `camera` and
with frame `gravity`, each read back by trimesh. From each file alone (its scene extras'
`world_from_camera1` and its root node, as any glTF reader sees them) the true floor normal of view 1
(`evaluation.gt_planes.true_floor_normal` of the true depth, camera 1 frame) is mapped into the file's glTF
axes; the row is its angle to glTF +Y ("up" to every glTF viewer). Also the network's floor instance
(`network_floor`) in the same file, and the export time of both frames.
"""

from __future__ import annotations

import argparse
import io
import sys
import time

import numpy as np


def say(line: str) -> None:
    sys.stdout.write(line + "\n")


def _deg(a: np.ndarray, b: np.ndarray) -> float:
    c = float(a @ b / np.linalg.norm(a) / np.linalg.norm(b))
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def file_up_angle(glb_bytes: bytes, n_camera1: np.ndarray) -> float:
    """Angle between glTF +Y and a camera-1 direction, as the file maps it (extras + root node)."""
    import trimesh

    from plana3r_core.export.glb import read_glb_json

    extras = read_glb_json(glb_bytes)["scenes"][0]["extras"]
    W = np.array(extras["world_from_camera1"])[:3, :3]
    scene = trimesh.load(io.BytesIO(glb_bytes), file_type="glb", force="scene")
    root = scene.graph.transforms.children[scene.graph.base_frame][0]
    R_root = np.asarray(scene.graph.get(root)[0])[:3, :3]  # the root node's rotation into glTF axes
    return _deg(R_root @ W @ n_camera1, np.array([0.0, 1.0, 0.0]))


def network_floor(recon) -> np.ndarray | None:
    """The normal of the network's floor instance: the plane marked floor (or of kind floor), else the
    floor the planes show (`twoview.floor.floor_from_planes`, as `plana3r eval --gravity` does)."""
    from plana3r_core.twoview.floor import floor_from_planes

    pl = next((p for p in recon.planes if p.floor or p.kind == "floor"), None)
    if pl is not None:
        return np.asarray(pl.normal, np.float64)
    cue = floor_from_planes(recon.planes)
    return None if cue is None else np.asarray(cue.normal, np.float64)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", action="append", required=True)
    ap.add_argument("--max-pairs", type=int, default=8)
    args = ap.parse_args()

    import torch

    from plana3r_core.evaluation.gt_planes import true_floor_normal
    from plana3r_core.evaluation.pairs import resolve
    from plana3r_core.export import glb
    from plana3r_core.export.frame import export_frame
    from plana3r_core.model import load_model
    from plana3r_core.options import ReconstructOptions
    from plana3r_core.pipeline import reconstruct

    torch.set_num_threads(1)
    model = load_model("tiny")
    from frame_export_cost import cpu_kind

    say(f"cpu: {cpu_kind()}")
    say("| set | pair | gravity source | true floor vs up: camera file | gravity file | network floor: "
        "camera | gravity | export ms camera / gravity |")  # fmt: skip
    say("|---|---|---|---|---|---|---|---|")
    rows = []
    for spec in args.data:
        for ps in resolve(spec, max_pairs=args.max_pairs):
            for pair in ps:
                truth = true_floor_normal(pair.depth[0], pair.K[0])
                if truth is None:
                    continue
                truth = truth if truth @ [0, -1.0, 0] > 0 else -truth  # facing up (towards -y of a level cam)
                recon = reconstruct(pair.images, pair.K, model, ReconstructOptions())
                out, ms = {}, {}
                for frame in ("camera", "gravity"):
                    t0 = time.perf_counter()
                    out[frame] = glb.export_glb(recon, frame=export_frame(recon, frame))
                    ms[frame] = 1e3 * (time.perf_counter() - t0)
                floor = network_floor(recon)
                row = {
                    "camera": file_up_angle(out["camera"], truth),
                    "gravity": file_up_angle(out["gravity"], truth),
                    "net_camera": None if floor is None else file_up_angle(out["camera"], floor),
                    "net_gravity": None if floor is None else file_up_angle(out["gravity"], floor),
                }
                rows.append(row)
                net = (
                    ("—", "—") if floor is None else (f"{row['net_camera']:.1f}", f"{row['net_gravity']:.1f}")
                )
                say(f"| {ps.name} | {pair.name} | {recon.gravity.source if recon.gravity else 'null'} | "
                    f"{row['camera']:.1f} | {row['gravity']:.1f} | {net[0]} | {net[1]} | "
                    f"{ms['camera']:.0f} / {ms['gravity']:.0f} |")  # fmt: skip
    for key, name in (("camera", "camera file"), ("gravity", "gravity file")):
        a = np.array([r[key] for r in rows])
        say(f"true floor vs the file's up, {name}: median {np.median(a):.1f} deg, p90 "
            f"{np.percentile(a, 90):.1f} deg, within 5 deg {np.mean(a <= 5):.0%} "
            f"({len(a)} pairs)")  # fmt: skip


if __name__ == "__main__":
    main()
