"""One rescale for every length of result.json (plana3r_core.scaling.rescale_run; docs/api.md "Known scale").

Each hint runs on a synthetic room of known scale, twice: with the room's true value and with twice it.  Every
field of result.json marked as a length in export/result_schema.py (`length_fields`) must double with the
hint (areas: x4; poses: their translation; `NETWORK_METRES`: unchanged), and the fields the room knows the
truth of (the translation, the floor's camera height, the floor plane's offset, the known distance's points)
are compared with it.  A field whose name says metres but carries no mark fails
`test_every_length_named_field_is_marked`, so a new field cannot be forgotten silently."""

from __future__ import annotations

import re

import numpy as np
import pytest

from plana3r_core.export.result_schema import length_fields, schema_fields
from plana3r_core.export.summary import build_summary
from plana3r_core.model import load_model
from plana3r_core.options import MergeOptions, ReconstructOptions
from plana3r_core.pipeline import reconstruct
from plana3r_core.planes import merge as merge_mod

LENGTH_NAME = re.compile(r"(_m|_m2)$|^T_|^(offset|centroid|boundary|height|width|length|area)$")
KD_P, KD_Q = (120, 220), (40, 100)  # pixels of view 0 on textured surfaces both photos see (matched)


@pytest.fixture(scope="module")
def model():
    return load_model("tiny")


@pytest.fixture(scope="module")
def room(hint_room) -> dict:
    return hint_room


def _gt_point(room, x: int, y: int) -> np.ndarray:
    return room["depth"][0][y, x] * np.linalg.solve(room["K"][0], [x, y, 1.0])


def _true_floor_height(room, normal: np.ndarray) -> float:
    """Camera 1's distance to the room's true plane (from its rendered truth) whose normal is `normal`'s."""
    n_true, ids = room["normal"][0], room["plane_id"][0]
    up = (n_true @ normal > 0.97) & (ids > 0)
    floor_id = np.bincount(ids[up]).argmax()
    v, u = np.nonzero(ids == floor_id)
    X = room["depth"][0][v, u, None] * (np.c_[u, v, np.ones(len(u))] @ np.linalg.inv(room["K"][0]).T)
    n = n_true[v, u].mean(0)
    n /= np.linalg.norm(n)
    return float(np.median(-(X @ n)))


def _hint(room, kind: str, times: float) -> dict:
    if kind == "baseline_m":
        return {"baseline_m": times * float(np.linalg.norm(room["T_1_from_2"][:3, 3]))}
    if kind == "known_distance":
        d = float(np.linalg.norm(_gt_point(room, *KD_P) - _gt_point(room, *KD_Q)))
        return {"known_distance": {"p": KD_P, "q": KD_Q, "distance_m": times * d}}
    poses = [np.array(T) for T in room["T_world_from_cam"]]
    for T in poses:
        T[:3, 3] *= times
    return {"poses": [T.tolist() for T in poses]}


def _values(doc, path: str) -> list[tuple[str, object]]:
    """The leaves of result.json (a dict) at a schema path (`[]`: every item of a list or dict)."""
    out = [("", doc)]
    for part in path.split("."):
        name, many = part.removesuffix("[]"), part.endswith("[]")
        nxt = []
        for where, node in out:
            if not isinstance(node, dict) or node.get(name) is None:
                continue
            child = node[name]
            if many:
                items = child.items() if isinstance(child, dict) else enumerate(child)
                nxt += [(f"{where}.{name}[{i}]", c) for i, c in items]
            else:
                nxt.append((f"{where}.{name}", child))
        out = nxt
    return out


def _polygon_size(P: np.ndarray) -> np.ndarray:
    c = P.mean(0)
    return np.r_[c, np.sqrt(((P - c) ** 2).sum(1).max())]


def test_every_length_named_field_is_marked() -> None:
    marked = length_fields()
    fields = schema_fields()
    unit = {p: f.json_schema_extra.get("unit") if isinstance(f.json_schema_extra, dict) else None
            for p, f in fields.items()}  # fmt: skip
    unmarked = [p for p in fields if LENGTH_NAME.search(p.rsplit(".", 1)[-1]) and not unit[p]]
    assert not unmarked, f"mark these result.json lengths in export/result_schema.py: {unmarked}"
    assert {
        "views[].T_1_from_k",
        "views[].translation_m",
        "planes[].offset",
        "planes[].area_m2",
        "planes[].centroid",
        "planes[].boundary",
        "floor.camera_height_m",
        "scale.points_m",
    } <= set(marked)


@pytest.fixture(scope="module")
def runs(model, room) -> dict:
    """Per hint: result.json with the true hint and with twice it (no refinement: the optimiser's stopping
    rule is not scale-free; the depth-shape step runs, as by default with a hint).  The merge's thresholds
    are metres (options.MergeOptions, planes.merge.ADJACENCY_GAP_M): the x2 run has them x2 (areas x4), so
    that the same planes merge (the floor is found before the hint, at the network's scale)."""
    gap, out = merge_mod.ADJACENCY_GAP_M, {}
    for kind in ("baseline_m", "known_distance", "poses"):
        out[kind] = []
        for times in (1.0, 2.0):
            m = MergeOptions()
            merge = m.model_copy(update={"distance_m": m.distance_m * times, "min_area_m2": m.min_area_m2 *
                                         times**2, "fine_distance_m": m.fine_distance_m * times})  # fmt: skip
            opts = ReconstructOptions(refine=False, merge=merge, scale=_hint(room, kind, times))
            merge_mod.ADJACENCY_GAP_M = gap * times
            try:
                r = reconstruct(room["images"], room["K"], model, opts)
            finally:
                merge_mod.ADJACENCY_GAP_M = gap
            out[kind].append(build_summary(r).model_dump(mode="json"))
    return out


@pytest.mark.parametrize("kind", ["baseline_m", "known_distance", "poses"])
def test_every_length_field_follows_the_hint(runs, kind) -> None:
    one, two = (dict(r) for r in runs[kind])
    assert one["scale_source"] == kind.removesuffix("_m")
    # the planes in both runs, paired by their members and normal (the merge's float ties may split one of
    # 60 differently at another scale): at least 90 % of them, the floor among them
    key = {id(p): (p["num_primitives"], tuple(np.round(p["normal"], 4))) for r in (one, two)
           for p in r["planes"]}  # fmt: skip
    by_key = {key[id(p)]: p for p in two["planes"]}
    pairs = [(p, by_key[key[id(p)]]) for p in one["planes"] if key[id(p)] in by_key]
    assert len(pairs) >= 0.9 * max(len(one["planes"]), len(two["planes"]))
    assert any(a["floor"] and b["floor"] for a, b in pairs)
    one["planes"], two["planes"] = [a for a, _ in pairs], [b for _, b in pairs]
    checked, ratios = 0, []
    for path, mark in length_fields().items():
        a, b = _values(one, path), _values(two, path)
        assert [w for w, _ in a] == [w for w, _ in b], path  # the same planes, the same fields
        for (where, x), (_, y) in zip(a, b, strict=True):
            x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
            if mark.get("scale") == "network":
                want = x
            elif mark["unit"] == "pose":
                want = x.copy()
                want[:3, 3] *= 2
            else:
                want = x * (4.0 if mark["unit"] == "m2" else 2.0)
            # float32 fits, rasterised areas (union on a grid): 2 % (4 % for an area); a forgotten one: 2x off
            # a plane's width/height are the extents of that polygon: 4 % as well (measured up to 3.3 %)
            rtol = 0.04 if mark["unit"] == "m2" or ".dimensions." in where else 0.02
            atol = 1e-3
            if path.endswith("boundary"):  # the union's polygon is simplified with tolerances of its own: the
                ratios.append(_polygon_size(y)[3] / _polygon_size(x)[3])  # median size ratio over the planes
                continue
            np.testing.assert_allclose(y, want, rtol=rtol, atol=atol, err_msg=f"{where} ({mark})")
            checked += 1
    assert np.median(ratios) == pytest.approx(2.0, rel=0.02) and len(ratios) == len(one["planes"])
    assert checked > 20 and one["floor"] is not None and len(one["planes"]) > 1


# measured on this room (docs/api.md "Known scale", docs/runs/2026-12-25-honest-checks.md): the known distance
# is 1.8 % short of the truth where its points are right (the matched pose's direction is 0.6 deg off, which
# puts the triangulated depth 1.8 % off its baseline); the floor plane instance is the network's primitives
# (10 deg off the photos' floor normal), its offset 20-26 % off the true height before the room stage, 36-38 %
# after it (Run 11: the room stage's floor is the lowest large horizontal instance, its pieces merged)
TRANSLATION_REL = {"baseline_m": 1e-6, "known_distance": 0.04, "poses": 1e-5}
CAMERA_HEIGHT_REL = {"baseline_m": 0.005, "known_distance": 0.03, "poses": 0.005}
FLOOR_OFFSET_REL = 0.4


@pytest.mark.parametrize("kind", ["baseline_m", "known_distance", "poses"])
def test_lengths_against_the_room(runs, room, kind) -> None:
    one = runs[kind][0]
    b = float(np.linalg.norm(room["T_1_from_2"][:3, 3]))
    assert np.linalg.norm(one["views"][1]["translation_m"]) == pytest.approx(b, rel=TRANSLATION_REL[kind])
    np.testing.assert_allclose(
        np.asarray(one["views"][1]["T_1_from_k"])[:3, 3], one["views"][1]["translation_m"]
    )
    floor = one["floor"]
    h_true = _true_floor_height(room, np.asarray(floor["normal"]))
    assert floor["camera_height_m"] == pytest.approx(h_true, rel=CAMERA_HEIGHT_REL[kind])
    (plane,) = [p for p in one["planes"] if p["floor"]]
    assert plane["offset"] == pytest.approx(h_true, rel=FLOOR_OFFSET_REL)
    if kind == "known_distance":
        for X, xy in zip(one["scale"]["points_m"], (KD_P, KD_Q), strict=True):
            np.testing.assert_allclose(X, _gt_point(room, *xy), rtol=0.02)
