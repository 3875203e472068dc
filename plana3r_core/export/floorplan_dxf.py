"""floorplan.dxf: the floor plan for CAD tools, written with ezdxf (metres, `$INSUNITS` 6).

    data = floorplan_dxf(plan)      # bytes, or None when there is nothing to draw (no floor, no walls)

Layers: WALLS (one LWPOLYLINE per wall, from its start to its end, constant width `WALL_WIDTH_M`, in the
order of layout.json's walls: wall k is the k-th polyline),
DIMENSIONS (one aligned DIMENSION per wall, its measurement the wall's length), FLOOR (the floor polygons,
closed), OUTLINE (the room outline when the walls close), CAMERAS (a point per camera).  The drawing is the
gravity frame's (x, y) on the floor plane, seen from above.  ezdxf's own audit runs before it is written.
"""

from __future__ import annotations

import io

import ezdxf
from ezdxf import units

from plana3r_core.export.floorplan import skip_reason
from plana3r_core.room.layout import Layout

WALL_WIDTH_M = 0.1  # drawn wall thickness (the plan measures the walls' inner faces)
DIM_OFFSET_M = 0.35  # dimension lines this far inside the room from their wall


def floorplan_dxf(plan: Layout) -> bytes | None:
    if skip_reason(plan) is not None:
        return None
    doc = ezdxf.new("R2010", setup=True)
    doc.units = units.M  # $INSUNITS 6
    doc.header["$MEASUREMENT"] = 1  # metric
    for name, colour in (("WALLS", 7), ("DIMENSIONS", 1), ("FLOOR", 8), ("OUTLINE", 9), ("CAMERAS", 5)):
        doc.layers.add(name, color=colour)
    msp = doc.modelspace()
    for P in plan.floor_polygons:
        msp.add_lwpolyline([tuple(p) for p in P], close=True, dxfattribs={"layer": "FLOOR"})
    if plan.enclosed is not None:
        msp.add_lwpolyline([tuple(p) for p in plan.enclosed], close=True, dxfattribs={"layer": "OUTLINE"})
    for w in plan.walls:
        a, b = (float(w.start[0]), float(w.start[1])), (float(w.end[0]), float(w.end[1]))
        msp.add_lwpolyline([a, b], dxfattribs={"layer": "WALLS", "const_width": WALL_WIDTH_M})
        if w.length_m < 1e-3:
            continue
        # aligned dimension on the room's side of the wall (ezdxf: distance > 0 is left of p1 -> p2)
        d = w.end - w.start
        left = (-d[1], d[0])
        side = 1.0 if left[0] * w.normal[0] + left[1] * w.normal[1] > 0 else -1.0
        dim = msp.add_aligned_dim(p1=a, p2=b, distance=side * DIM_OFFSET_M, dimstyle="EZDXF",
                                  dxfattribs={"layer": "DIMENSIONS"})  # fmt: skip
        dim.render()
    for cam in plan.cameras:
        msp.add_point((float(cam.position[0]), float(cam.position[1])), dxfattribs={"layer": "CAMERAS"})
    auditor = doc.audit()
    if auditor.has_errors:
        raise RuntimeError(f"ezdxf's audit found {len(auditor.errors)} errors in floorplan.dxf")
    buf = io.StringIO()
    doc.write(buf)
    return buf.getvalue().encode("utf-8")
