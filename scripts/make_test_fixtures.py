"""Build the small real-data test fixture `tests/data/real/` from the full real data sets.

    python scripts/make_test_fixtures.py --src ../shared/data/real --out tests/data/real

The fixture keeps the layout of the full sets (`<source>/<scene>/scene.json`, `rgb/`, `depth/` uint16
mm, `intrinsics.txt`, `poses_c2w.txt`, `<source>/pairs_index.json`), so the same readers read both. It
holds only frames under terms that allow redistribution (TUM RGB-D: CC BY 4.0; DeepVideoMVS HoloLens
sample: MIT); rgb and depth files are copied byte-exact. ScanNet-derived frames (non-commercial) are NOT
copied: the separate-depth-camera layout (ScanNet-style `K_depth`, `depth_width`, `depth_height`) is
covered by `kdepth_tum/`, generated here from three TUM fr3 frames: their colour is resampled to a larger
colour camera (`K_COLOR`, 1024x768, JPEG), their depth stays on the original 640x480 grid with the TUM K
as `K_depth`. See tests/data/real/SOURCE.md.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

import numpy as np
from PIL import Image

DEMON = ("pair_00001", "pair_00028")  # pair_00001: the pair most tests upload
HOLOLENS = ("000", ("00003", "00006", "00018"))  # covisibility 0.86 and 0.27: both ends of the overlap range
TUM_FR3 = (
    "fr3_long_office_household",
    # two RGB-D frames (2 cm apart) and one RGB-only frame 0.2 m away (the wide pose-only pairs)
    ("1341847980.786856", "1341847981.222978", "1341847982.730674"),
)
KDEPTH_FRAMES = ("1341847980.786856", "1341847980.822978", "1341847980.854676")  # consecutive 30 Hz frames
COLOR_SIZE = (1024, 768)
K_COLOR = np.array([[880.0, 0.0, 511.5], [0.0, 880.0, 383.5], [0.0, 0.0, 1.0]])


def _copy_scene(src: Path, dst: Path, keep: set[str] | None) -> dict:
    m = json.loads((src / "scene.json").read_text())
    if keep is not None:
        m["frames"] = [f for f in m["frames"] if str(f["id"]) in keep]
    dst.mkdir(parents=True, exist_ok=True)
    for f in m["frames"]:
        for key in ("rgb", "depth"):
            if f.get(key):
                (dst / f[key]).parent.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(src / f[key], dst / f[key])
    (dst / "scene.json").write_text(json.dumps(m, indent=1) + "\n")
    shutil.copyfile(src / "intrinsics.txt", dst / "intrinsics.txt")
    _write_poses(dst, m)
    return m


def _write_poses(dst: Path, m: dict) -> None:
    lines = ["# frame_id then T_world_from_cam (camera-to-world) 4x4 row-major, metres"]
    for f in m["frames"]:
        if f.get("T_world_from_cam") is not None:
            vals = " ".join(f"{v:.9g}" for v in np.asarray(f["T_world_from_cam"], float).ravel())
            lines.append(f"{f['id']} {vals}")
    (dst / "poses_c2w.txt").write_text("\n".join(lines) + "\n")


def _copy_index(src: Path, dst: Path, scenes: dict[str, set[str] | None]) -> None:
    idx = json.loads((src / "pairs_index.json").read_text())
    idx["pairs"] = [
        p
        for p in idx["pairs"]
        if p["scene"] in scenes
        and (scenes[p["scene"]] is None or {str(p["frame0"]), str(p["frame1"])} <= scenes[p["scene"]])
    ]
    (dst / "pairs_index.json").write_text(json.dumps(idx, indent=1) + "\n")


def _color_from_tum(rgb: np.ndarray, K_tum: np.ndarray) -> np.ndarray:
    """The TUM colour image as seen by a pinhole camera with K_COLOR and COLOR_SIZE (same optical centre)."""
    import cv2

    W, H = COLOR_SIZE
    u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    x = (u - K_COLOR[0, 2]) / K_COLOR[0, 0]
    y = (v - K_COLOR[1, 2]) / K_COLOR[1, 1]
    mu = (K_tum[0, 0] * x + K_tum[0, 2]).astype(np.float32)
    mv = (K_tum[1, 1] * y + K_tum[1, 2]).astype(np.float32)
    return cv2.remap(rgb, mu, mv, interpolation=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REPLICATE)


def _make_kdepth(src_scene: Path, dst: Path) -> None:
    m = json.loads((src_scene / "scene.json").read_text())
    K_tum = np.asarray(m["K"], float)
    frames = {str(f["id"]): f for f in m["frames"]}
    (dst / "rgb").mkdir(parents=True, exist_ok=True)
    (dst / "depth").mkdir(parents=True, exist_ok=True)
    out_frames = []
    for i, fid in enumerate(KDEPTH_FRAMES):
        f = frames[fid]
        rgb = np.asarray(Image.open(src_scene / f["rgb"]).convert("RGB"))
        Image.fromarray(_color_from_tum(rgb, K_tum)).save(dst / "rgb" / f"{i}.jpg", quality=90)
        shutil.copyfile(src_scene / f["depth"], dst / "depth" / f"{i}.png")
        frame = {"id": str(i), "rgb": f"rgb/{i}.jpg", "depth": f"depth/{i}.png"}
        out_frames.append(frame | {"T_world_from_cam": f["T_world_from_cam"], "tum_rgb_timestamp": fid})
    doc = {
        "source": "generated from TUM RGB-D fr3/long_office_household (CC BY 4.0) by "
        "scripts/make_test_fixtures.py",
        "scene": "kdepth_0000",
        "width": COLOR_SIZE[0],
        "height": COLOR_SIZE[1],
        "K": K_COLOR.tolist(),
        "K_depth": K_tum.tolist(),
        "depth_width": 640,
        "depth_height": 480,
        "depth_units": "uint16 PNG, millimetres (value/1000 = metres), 0 = invalid",
        "depth_scale": 1000.0,
        "pose_convention": m["pose_convention"],
        "notes": (
            "ScanNet-style separate depth camera: colour 1024x768 with K (resampled from the TUM 640x480 "
            "colour image, same optical centre, JPEG q90), depth 640x480 uint16 mm with K_depth = the TUM "
            "Freiburg3 K (depth files copied byte-exact). Three consecutive 30 Hz frames (1-3 mm baselines)."
        ),
        "frames": out_frames,
    }
    (dst / "scene.json").write_text(json.dumps(doc, indent=1) + "\n")
    np.savetxt(dst / "intrinsics.txt", K_COLOR, fmt="%.6f")
    _write_poses(dst, doc)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--src", type=Path, required=True, help="the full real-data root (e.g. ../shared/data/real)"
    )
    ap.add_argument("--out", type=Path, default=Path("tests/data/real"))
    a = ap.parse_args()
    for sub in ("demon_tum_rgbd", "hololens_dvmvs", "tum_fr3_long_office", "kdepth_tum"):
        shutil.rmtree(a.out / sub, ignore_errors=True)
    for name in DEMON:
        _copy_scene(a.src / "demon_tum_rgbd" / name, a.out / "demon_tum_rgbd" / name, None)
    _copy_index(a.src / "demon_tum_rgbd", a.out / "demon_tum_rgbd", dict.fromkeys(DEMON))
    for source, (scene, ids) in (("hololens_dvmvs", HOLOLENS), ("tum_fr3_long_office", TUM_FR3)):
        _copy_scene(a.src / source / scene, a.out / source / scene, set(ids))
        _copy_index(a.src / source, a.out / source, {scene: set(ids)})
    _make_kdepth(a.src / "tum_fr3_long_office" / TUM_FR3[0], a.out / "kdepth_tum" / "kdepth_0000")


if __name__ == "__main__":
    main()
