"""docs/planes.md's floor-plan figures: floorplan.svg of two synthetic rooms (tests/room/layout_rooms.py: the
generator's room seen by 8 tilted views, and a room whose walls meet at 77-107°), rendered by headless
Chromium (Debian's, through Playwright) into docs/img/floorplan_room.png and docs/img/floorplan_angles.png.

    python scripts/research/layout_figures.py
    python scripts/research/layout_figures.py --render PLAN.svg OUT.png     # any floorplan.svg
"""

from __future__ import annotations

import base64
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests" / "room"))

from layout_rooms import centred_ring, polygon_room, reconstruct_room, ring_cameras, room  # noqa: E402

from plana3r_core.export.floorplan import floorplan_svg  # noqa: E402
from plana3r_core.room.layout import room_layout  # noqa: E402

ARGS = ["--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist", "--no-sandbox"]


def main() -> None:
    from playwright.sync_api import sync_playwright

    if sys.argv[1:2] == ["--render"]:
        svgs = {Path(sys.argv[3]): Path(sys.argv[2]).read_bytes()}
    else:
        svgs = {
            ROOT / "docs" / "img" / name: floorplan_svg(room_layout(run.recon))
            for name, run in _rooms().items()
        }
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path="/usr/bin/chromium", args=ARGS, headless=True)
        page = browser.new_page(viewport={"width": 900, "height": 900})
        for out, svg in svgs.items():
            data = base64.b64encode(svg).decode()
            page.set_content(f'<body style="margin:0"><img id="plan" src="data:image/svg+xml;base64,{data}">')
            page.wait_for_function("document.getElementById('plan').naturalWidth > 0")
            page.locator("#plan").screenshot(path=str(out))
        browser.close()


def _rooms() -> dict:
    scene = room(3)
    rooms = {
        "floorplan_room.png": reconstruct_room(scene, ring_cameras(scene)),
        "floorplan_angles.png": reconstruct_room(
            polygon_room([(0, 0), (4.2, 0), (3.4, 3.6), (0.3, 3.0)]), centred_ring((2.0, 1.6))
        ),
    }
    return rooms


if __name__ == "__main__":
    main()
