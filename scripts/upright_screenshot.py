"""Screenshot the web page's 3D view of a real pair in camera 1's frame and upright, for docs/planes.md.

    python scripts/upright_screenshot.py /work/shared/data/real/hololens_dvmvs/000 --frames 00362,00365 \
        --out docs/img/upright_view.png

Runs the pipeline (tiny model, as `plana3r reconstruct`) on two frames of a scene folder (scene.json, rgb/;
the first two frames without --frames), writes scene.glb with the exporter (camera frame: the page's toggle
turns it upright from the GLB's own gravity extras), serves it through the browser tests' fake API
(tests/browser/fake_api.py: the page as the service serves it) and takes the viewer's picture in headless
Chromium with the "upright" toggle off (top row) and on (bottom row), from behind camera 1 (the page's own
framing, left) and from camera 1's left at about eye height (right: a level floor is a horizontal line).
Prints the scene's gravity and, for every plane marked floor (or of kind floor, or the floor the planes
show: `twoview.floor.floor_from_planes`), its normal's angle to world up and its height in the upright frame.
"""

from __future__ import annotations

import argparse
import io
import json
import sys
from pathlib import Path

import numpy as np
from PIL import Image

REPO = Path(__file__).resolve().parents[1]


def say(line: str) -> None:
    sys.stdout.write(line + "\n")


def reconstruct_pair(scene_dir: Path, frame_ids: list[str] | None):
    from plana3r_core.inputs.preprocess import load_image
    from plana3r_core.model import load_model
    from plana3r_core.options import ReconstructOptions
    from plana3r_core.pipeline import reconstruct

    scene = json.loads((scene_dir / "scene.json").read_text())
    frames = (
        scene["frames"][:2]
        if not frame_ids
        else [f for i in frame_ids for f in scene["frames"] if f["id"] == i]
    )
    if len(frames) != 2:
        raise SystemExit(f"need two frames, found {[f['id'] for f in frames]}")
    images = [load_image(scene_dir / f["rgb"]) for f in frames]
    K = np.array(scene["K"], float)
    return reconstruct(images, [K, K], load_model("tiny"), ReconstructOptions()), [
        scene_dir / f["rgb"] for f in frames
    ]


def report(recon) -> None:
    from plana3r_core.export.frame import export_frame

    ef = export_frame(recon, "gravity")
    g = ef.gravity
    up = np.round(g.up, 3).tolist()
    say(f"gravity: source {g.source}, confidence {g.confidence:.2f}, up (camera 1) {up}, floor height "
        f"{g.floor_height_m}; reason: {g.reason}")  # fmt: skip
    R, t = ef.world_from_1[:3, :3], ef.world_from_1[:3, 3]
    from plana3r_core.twoview.floor import floor_from_planes

    cue = floor_from_planes(recon.planes)  # the floor the planes show, beside any plane marked floor
    for p in recon.planes:
        if p.floor or p.kind == "floor" or (cue is not None and p.id == cue.plane_id):
            n = R @ p.normal
            height = -(p.offset - n @ t) / max(abs(n[2]), 1e-9) * np.sign(n[2])  # plane z where x = y = 0
            tilt = np.degrees(np.arccos(min(1.0, abs(n[2]))))
            say(f"floor plane {p.id}: normal {tilt:.1f} deg from world up, z = {height:+.3f} m at the origin")


SIDE_VIEW = """() => {
  const v = document.getElementById('viewer').sceneViewer;  // the page's viewer (a test hook)
  const t = v.controls.target.clone();
  const d = v.camera.position.distanceTo(t);
  const behind = v.eyeDirection().setY(0).normalize();
  v.camera.position.set(t.x - behind.z * d, t.y + 0.03 * d, t.z + behind.x * d);  // from camera 1's left
  v.controls.update();
  v.render();
}"""


def screenshots(glb_bytes: bytes, photos: list[Path]) -> list[bytes]:
    """The viewer: from behind camera 1, then from its side at eye height; toggle off, then on."""
    import httpx
    from playwright.sync_api import sync_playwright

    sys.path.insert(0, str(REPO / "tests" / "browser"))
    from conftest import CHROMIUM, CHROMIUM_ARGS
    from fake_api import FakeApi

    with FakeApi(glb=glb_bytes) as api, sync_playwright() as pw:
        files = [("images", (p.name, p.read_bytes(), "image/png")) for p in photos]
        job = httpx.post(api.url + "/v1/jobs", files=files).json()
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
        page = browser.new_page(viewport={"width": 1100, "height": 900})
        page.goto(api.url + f"/#job={job['id']}")
        page.wait_for_selector("#viewer[data-state=ready]")
        shots = []
        for upright in (False, True):
            page.set_checked("#upright", upright)
            page.wait_for_selector(f"#viewer[data-upright={str(upright).lower()}]")
            shots.append(page.locator("#viewer").screenshot())
            page.evaluate(SIDE_VIEW)
            shots.append(page.locator("#viewer").screenshot())
            page.click("#reset-view")
        browser.close()
    return shots


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scene", type=Path, help="a scene folder with scene.json and rgb/")
    ap.add_argument("--frames", help="two frame ids, comma-separated (default: the first two)")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()

    from plana3r_core.export import glb

    recon, photos = reconstruct_pair(args.scene, args.frames.split(",") if args.frames else None)
    report(recon)
    shots = [Image.open(io.BytesIO(x)).convert("RGB") for x in screenshots(glb.export_glb(recon), photos)]
    w, h = shots[0].size
    out = Image.new("RGB", (2 * w + 8, 2 * h + 8), (255, 255, 255))
    for i, shot in enumerate(shots):  # rows: off, upright; columns: from behind, from the side
        out.paste(shot, ((i % 2) * (w + 8), (i // 2) * (h + 8)))
    scale = min(1.0, 1200 / out.width)
    out = out.resize((round(out.width * scale), round(out.height * scale)), Image.LANCZOS)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    out.save(args.out, optimize=True)
    say(f"wrote {args.out} (top: camera 1's frame, bottom: upright; left: from behind camera 1, right: side)")


if __name__ == "__main__":
    main()
