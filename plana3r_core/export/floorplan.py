"""layout.json and floorplan.svg: the floor plan of `room.layout.room_layout` (the DXF: floorplan_dxf.py).

    data = layout_json(plan)        # bytes, the layout (docs/api.md, "The floor plan")
    svg = floorplan_svg(plan)       # bytes, or None when there is nothing to draw (no floor, no walls)

Both are in the gravity frame (x, y on the floor plane, metres).  The SVG draws the floor seen (grey), the
room outline, the walls (black; their lengths as text beside them, except open pieces under
`LABEL_MIN_M`), the corners' angles where they are not
90 ± 1 degrees, the cameras (dots with their viewing direction) and a scale bar; its y axis points up the
page (the plan seen from above: +x right, +y up).
"""

from __future__ import annotations

import json
import math
from xml.sax.saxutils import escape

import numpy as np

from plana3r_core.room.layout import Layout

LAYOUT_VERSION = 1
_PX_PER_M = 100.0  # SVG user units per metre
_MARGIN_PX = 60.0
LABEL_MIN_M = 0.5  # walls not seen end to end and shorter than this get no length label


def _r(x: float, nd: int = 4) -> float:
    return round(float(x), nd)


def _pt(p) -> list[float]:
    return [_r(v) for v in p]


def skip_reason(plan: Layout) -> str | None:
    """Why floorplan.svg / floorplan.dxf cannot be drawn (None: they can)."""
    if plan.empty:
        return f"the layout has no floor and no walls to draw ({plan.warning or 'no planes'})"
    return None


def layout_dict(plan: Layout) -> dict:
    return {
        "version": LAYOUT_VERSION,
        "frame": "gravity",
        "units": "m",
        "T_world_from_1": [[float(x) for x in row] for row in plan.T_world_from_1],
        "gravity_source": plan.gravity_source,
        "scale_source": plan.scale_source,
        "confidence": plan.confidence,
        "layout_warning": plan.warning,
        "floor": {
            "plane_ids": list(plan.floor_plane_ids),
            "z_m": None if plan.floor_z is None else _r(plan.floor_z),
            "polygons": [[_pt(p) for p in P] for P in plan.floor_polygons],
            "seen_area_m2": _r(plan.floor_seen_m2),
            "area_m2": _r(plan.floor_area_m2),
        },
        "outline": None if plan.enclosed is None else [_pt(p) for p in plan.enclosed],
        "enclosed_area_m2": None if plan.enclosed_area_m2 is None else _r(plan.enclosed_area_m2),
        "walls": [
            {
                "id": w.id,
                "plane_ids": list(w.plane_ids),
                "start": _pt(w.start),
                "end": _pt(w.end),
                "length_m": _r(w.length_m),
                "height_m": _r(w.height_m),
                "normal": _pt(w.normal),
                "closed": w.closed,
                "corners": list(w.corners),
            }
            for w in plan.walls
        ],  # fmt: skip
        "corners": [
            {
                "id": c.id,
                "point": _pt(c.point),
                "walls": list(c.walls),
                "angle_deg": _r(c.angle_deg, 3),
                "gap_m": _r(c.gap_m),
            }
            for c in plan.corners
        ],  # fmt: skip
        "cameras": [
            {
                "view": c.view,
                "position": _pt(c.position),
                "heading_deg": _r(c.heading_deg, 3),
                "height_above_floor_m": None
                if c.height_above_floor_m is None
                else _r(c.height_above_floor_m),
            }
            for c in plan.cameras
        ],  # fmt: skip
    }


def layout_json(plan: Layout) -> bytes:
    return json.dumps(layout_dict(plan), indent=2).encode()


def _bounds(plan: Layout) -> tuple[np.ndarray, np.ndarray]:
    pts = [np.asarray(P) for P in plan.floor_polygons]
    pts += [np.stack([w.start, w.end]) for w in plan.walls]
    pts += [np.asarray(c.position[:2])[None] for c in plan.cameras]
    allp = np.concatenate(pts) if pts else np.zeros((1, 2))
    return allp.min(0), allp.max(0)


def _nice_bar(span_m: float) -> float:
    """A round scale-bar length about a fifth of the plan's width."""
    target = max(span_m / 5, 0.1)
    base = 10 ** math.floor(math.log10(target))
    return next(b * base for b in (5, 2, 1) if b * base <= target)


def floorplan_svg(plan: Layout) -> bytes | None:
    if skip_reason(plan) is not None:
        return None
    lo, hi = _bounds(plan)
    s = _PX_PER_M
    width = (hi[0] - lo[0]) * s + 2 * _MARGIN_PX
    height = (hi[1] - lo[1]) * s + 2 * _MARGIN_PX + 40

    def xy(p) -> str:
        return f"{(p[0] - lo[0]) * s + _MARGIN_PX:.1f},{(hi[1] - p[1]) * s + _MARGIN_PX:.1f}"

    out = [
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{width:.0f}" height="{height:.0f}" '
        f'viewBox="0 0 {width:.1f} {height:.1f}" font-family="sans-serif" font-size="13">',
        f"<title>Floor plan ({escape(plan.scale_source)} scale, metres)</title>",
        f'<rect width="{width:.1f}" height="{height:.1f}" fill="white"/>',
    ]
    for P in plan.floor_polygons:
        pts = " ".join(xy(p) for p in P)
        out.append(f'<polygon class="floor" points="{pts}" fill="#e3e6ea" stroke="none"/>')
    if plan.enclosed is not None:
        pts = " ".join(xy(p) for p in plan.enclosed)
        out.append(
            f'<polygon class="outline" points="{pts}" fill="none" stroke="#8a96a3" stroke-dasharray="6 4"/>'
        )
    for w in plan.walls:
        a, b = xy(w.start).split(","), xy(w.end).split(",")
        look = 'stroke-width="6"' if w.closed else 'stroke-width="4" stroke-opacity="0.6"'
        out.append(
            f'<line class="wall" data-wall="{w.id}" x1="{a[0]}" y1="{a[1]}" x2="{b[0]}" y2="{b[1]}" '
            f'stroke="#111" {look} stroke-linecap="round"/>'
        )
        # a closed wall's label inside the room (its normal faces the cameras), an open piece's behind it
        mid = (w.start + w.end) / 2 + w.normal * (0.22 if w.closed else -0.22)
        d = w.end - w.start
        ang = -math.degrees(math.atan2(d[1], d[0]))
        if ang > 90 or ang < -90:
            ang += 180
        m = xy(mid).split(",")
        if not w.closed and w.length_m < LABEL_MIN_M:
            continue  # a short open piece (a recess's face): drawn, not labelled
        label = f"{w.length_m:.2f} m" + ("" if w.closed else " (seen)")
        style = "" if w.closed else ' fill="#666" font-size="11"'
        out.append(
            f'<text class="length" data-wall="{w.id}" x="{m[0]}" y="{m[1]}" text-anchor="middle"{style} '
            f'dominant-baseline="middle" transform="rotate({ang:.1f} {m[0]} {m[1]})">{label}</text>'
        )
    for c in plan.corners:
        if abs(c.angle_deg - 90.0) > 1.0:
            p = xy(c.point).split(",")
            out.append(
                f'<text class="angle" x="{p[0]}" y="{p[1]}" fill="#a33" dx="6" dy="-6">'
                f"{c.angle_deg:.0f}°</text>"
            )
    for cam in plan.cameras:
        p = xy(cam.position[:2]).split(",")
        h = math.radians(cam.heading_deg)
        tip = xy(cam.position[:2] + 0.3 * np.array([math.cos(h), math.sin(h)])).split(",")
        out.append(
            f'<line x1="{p[0]}" y1="{p[1]}" x2="{tip[0]}" y2="{tip[1]}" stroke="#2a7ab8" stroke-width="2"/>'
        )
        out.append(f'<circle class="camera" cx="{p[0]}" cy="{p[1]}" r="5" fill="#2a7ab8"/>')
        out.append(
            f'<text x="{p[0]}" y="{p[1]}" dx="7" dy="14" fill="#2a7ab8" font-size="11">{cam.view + 1}</text>'
        )
    bar = _nice_bar(hi[0] - lo[0])
    y0 = height - 28
    x0 = _MARGIN_PX
    out.append(
        f'<g class="scale-bar"><line x1="{x0}" y1="{y0}" x2="{x0 + bar * s:.1f}" y2="{y0}" stroke="#111" '
        f'stroke-width="3"/><line x1="{x0}" y1="{y0 - 6}" x2="{x0}" y2="{y0 + 6}" stroke="#111"/>'
        f'<line x1="{x0 + bar * s:.1f}" y1="{y0 - 6}" x2="{x0 + bar * s:.1f}" y2="{y0 + 6}" stroke="#111"/>'
        f'<text x="{x0 + bar * s + 8:.1f}" y="{y0 + 4}">{bar:g} m</text></g>'
    )
    floor = f"floor {plan.floor_area_m2:.2f} m²" if plan.floor_polygons or plan.enclosed is not None else ""
    note = f"{floor} · scale: {plan.scale_source}" if floor else f"scale: {plan.scale_source}"
    out.append(f'<text x="{x0 + bar * s + 70:.1f}" y="{y0 + 4}" fill="#555">{escape(note)}</text>')
    out.append("</svg>")
    return "\n".join(out).encode()
