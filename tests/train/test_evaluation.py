"""`plana3r eval`: pair sets, baselines, and an end-to-end run of the command."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from plana3r_cli.main import main
from plana3r_core.data import HELDOUT_SEED_BASE, TRAIN_SEED_LIMIT
from plana3r_core.data.real import DataFormatError
from plana3r_core.evaluation.baselines import sift_essential_pose
from plana3r_core.evaluation.evaluate import CLASSICAL, MODEL, TRIVIAL
from plana3r_core.evaluation.pairs import resolve, synthetic_eval_pair
from plana3r_core.metrics import relative_pose_error


def test_synthetic_set_uses_held_out_seeds() -> None:
    (s,) = resolve("synthetic:3")
    assert len(s) == 3 and all(x >= HELDOUT_SEED_BASE > TRAIN_SEED_LIMIT for x in s.seeds)
    assert len(resolve("synthetic")[0]) == 200
    with pytest.raises(ValueError):
        resolve("synthetic:0")


def test_real_root_gives_the_three_sources(real_data_dir) -> None:
    # the fixture holds 2 DeMoN pairs, 3 HoloLens frames (3 pairs) and 3 TUM fr3 frames (2 RGB-D + 1 RGB-only)
    sets = {s.name: s for s in resolve(str(real_data_dir), max_pairs=2)}
    assert set(sets) == {"demon_tum_rgbd", "hololens_dvmvs", "tum_fr3_long_office"}
    capped = {s.name: len(s) for s in resolve(str(real_data_dir), max_pairs=1)}  # below the fixture's counts
    assert capped["demon_tum_rgbd"] == 2  # every DeMoN pair, whatever max_pairs says
    assert capped["hololens_dvmvs"] == 1  # sampled down to max_pairs
    assert len(sets["hololens_dvmvs"]) == 2
    tum = sets["tum_fr3_long_office"]
    assert len(tum) == 2 and min(r.baseline_m for r in tum.refs) < 0.05  # one RGB-D pair (2 cm) ...
    assert max(r.baseline_m for r in tum.refs) > 0.1  # ... and one wide pose-only pair
    all_holo = resolve(str(real_data_dir / "hololens_dvmvs"), max_pairs=3)[0]
    ov = [r.overlap for r in all_holo.refs]
    assert len(ov) == 3 and min(ov) < 0.3 and max(ov) > 0.7  # sampled across overlaps
    (kd,) = resolve(str(real_data_dir / "kdepth_tum" / "kdepth_0000"))  # a single scene folder
    assert len(kd) == 3 and all(r.overlap > 0.8 for r in kd.refs)
    with pytest.raises(DataFormatError):
        resolve(str(real_data_dir / "no-such-folder"))


def test_sift_baseline_on_a_real_pair(real_data_dir) -> None:
    (s,) = resolve(str(real_data_dir / "demon_tum_rgbd"))
    pair = next(p for p in s if ":pair_00028:" in p.name)  # 17 deg apart, 55 % overlap
    c = sift_essential_pose(pair.images[0], pair.images[1], pair.K[0], pair.K[1])
    assert c.T_1_from_2 is not None and c.inliers >= 20
    assert abs(np.linalg.norm(c.T_1_from_2[:3, 3]) - 1) < 1e-6  # direction only
    e = relative_pose_error(c.T_1_from_2, pair.T_1_from_2)
    gt_angle = math.degrees(math.acos((np.trace(pair.T_1_from_2[:3, :3]) - 1) / 2))
    assert e.rotation_deg < min(3.0, gt_angle)  # far better than the identity
    assert e.translation_angle_deg < 30


def test_sift_baseline_on_a_synthetic_pair() -> None:
    p = synthetic_eval_pair(HELDOUT_SEED_BASE + 9, None)
    c = sift_essential_pose(p.images[0], p.images[1], p.K[0], p.K[1])
    e = relative_pose_error(c.T_1_from_2, p.T_1_from_2)
    assert e.rotation_deg < 3.0


def test_eval_command_end_to_end(tmp_path, real_data_dir, capsys) -> None:
    out = tmp_path / "eval.json"
    demon = str(real_data_dir / "demon_tum_rgbd")
    args = [
        "--data",
        "synthetic:2",
        "--data",
        demon,
        "--max-pairs",
        "2",
        "--threads",
        "1",
        "--json",
        str(out),
    ]
    rc = main(["eval", "--model", "tiny", *args])
    assert rc == 0
    doc = json.loads(out.read_text())
    syn, demon = doc["sets"]
    assert syn["pairs"] == 2 and demon["name"] == "demon_tum_rgbd"
    assert set(syn["methods"]) == {MODEL, TRIVIAL, CLASSICAL}
    m = syn["methods"][MODEL]
    assert m["depth"]["views"] == 4 and math.isfinite(m["depth"]["abs_rel"])
    assert 0 <= m["segmentation"]["RI"] <= 1 and m["pose"]["n"] == 2
    triv = syn["methods"][TRIVIAL]
    # identity pose: its rotation error is the GT rotation angle
    rows = syn["per_pair"]
    assert triv["pose"]["rotation_mean_deg"] == pytest.approx(
        np.mean([r["gt_rot_deg"] for r in rows]), abs=1e-6
    )
    assert triv["constant_depth_m"] > 0 and "translation_angle_median_deg" not in triv["pose"]
    assert "translation_median_m" not in syn["methods"][CLASSICAL]["pose"]
    assert "segmentation" not in demon["methods"][MODEL]  # no GT planes on real data
    table = capsys.readouterr().out
    assert "| model |" in table and "SIFT" in table


def test_eval_command_rejects_bad_data(tmp_path) -> None:
    assert main(["eval", "--data", str(tmp_path), "--model", "tiny"]) == 2
    assert main(["eval", "--data", "synthetic:2", "--model", "no-such-model"]) == 2


def test_a_failed_reconstruction_is_counted_not_fatal(monkeypatch) -> None:
    import plana3r_core.pipeline as pipeline
    from plana3r_core.evaluation.evaluate import evaluate_set
    from plana3r_core.model import build_model

    def broken(*args, **kwargs):
        raise RuntimeError("simulated failure")

    monkeypatch.setattr(pipeline, "reconstruct", broken)
    (s,) = resolve("synthetic:1")
    r = evaluate_set(build_model("tiny"), s, with_baselines=False)
    m = r["methods"][MODEL]
    assert m["failures"] == 1 and "simulated failure" in r["per_pair"][0]["error"]
    assert m["depth"]["coverage"] == 0.0
    assert m["pose"]["rotation_mean_deg"] == pytest.approx(r["per_pair"][0]["gt_rot_deg"], abs=1e-6)


def test_intrinsics_rows_replace_the_true_k_by_the_prior() -> None:
    """--intrinsics true,prior,matches: the prior rows run with a 26 mm-equivalent camera (26 x the diagonal /
    43.27) and report its error."""
    from plana3r_core.evaluation.evaluate import evaluate_set, format_focal_table
    from plana3r_core.inputs.photo import prior_intrinsics
    from plana3r_core.model import build_model
    from plana3r_core.options import ReconstructOptions

    (s,) = resolve("synthetic:1")
    p = next(iter(s))
    opts = ReconstructOptions(refine=False)
    r = evaluate_set(
        build_model("tiny"), s, with_baselines=False, options=opts, intrinsics=["true", "prior", "matches"]
    )
    names = [f"{MODEL} [K={k}]" for k in ("true", "prior", "matches")]
    assert list(r["methods"]) == names
    assert "focal" not in r["methods"][names[0]]
    h, w = p.images[0].shape[:2]
    f_prior = 26.0 * (w * w + h * h) ** 0.5 / 43.27
    prior_err = abs(f_prior / p.K[0][0, 0] - 1)
    assert prior_intrinsics(w, h).fx == pytest.approx(f_prior)
    assert r["methods"][names[1]]["focal"]["error_median"] == pytest.approx(prior_err, rel=1e-3)
    assert r["methods"][names[1]]["focal"]["from_matches"] == 0
    est = r["per_pair"][0][names[2]]["focal"]["estimate"]
    assert est is not None and est["prior_focal_px"] == pytest.approx(f_prior)
    assert "focal from the matches" in format_focal_table(r)


def test_eval_rejects_unknown_intrinsics_rows() -> None:
    assert main(["eval", "--data", "synthetic:1", "--intrinsics", "true,guess"]) == 2


def test_depth_shape_rows_per_hint() -> None:
    """--scale-hint none,baseline --depth-shape off,always: one row per hint and mode, each with its hint."""
    from plana3r_core.evaluation.evaluate import evaluate_set
    from plana3r_core.model import build_model
    from plana3r_core.options import ReconstructOptions

    (s,) = resolve("synthetic:1")
    s.seeds = [s.seeds[0] + 5]  # 204 matched inliers: enough triangulated points in both views
    r = evaluate_set(build_model("tiny"), s, with_baselines=False, options=ReconstructOptions(refine=False),
                     scale_hints=["none", "baseline"], depth_shapes=["off", "always"])  # fmt: skip
    names = [
        f"{MODEL} (scale hint: {h}), depth shape {m}" for h in ("none", "baseline") for m in ("off", "always")
    ]
    assert list(r["methods"]) == names
    assert all(
        r["methods"][n]["scale_hint"]["kind"] == h
        for n, h in zip(names, ["none"] * 2 + ["baseline"] * 2, strict=True)
    )
    row = r["per_pair"][0]
    assert row[names[2]]["scale"]["source"] == "baseline" and row[names[0]]["scale"]["source"] == "network"
    for n, m in zip(names, ["off", "always"] * 2, strict=True):  # 'always' moved both views, 'off' none
        assert row[n]["depth_shape_applied"] == ([True, True] if m == "always" else [None, None]), n
    for off, on in ((names[0], names[1]), (names[2], names[3])):  # and so their depth against the truth
        assert row[off]["abs_rel"] != row[on]["abs_rel"]


def test_eval_rejects_an_unknown_depth_shape_mode() -> None:
    assert main(["eval", "--data", "synthetic:1", "--depth-shape", "sometimes"]) == 2


def test_snap_rows_carry_the_room_numbers() -> None:
    """--snap off,on: one row per snapping mode, each with the room numbers of view 1 (planes against the true
    planes of the synthetic pair's depth, the floor)."""
    from plana3r_core.evaluation.evaluate import evaluate_set, format_room_table
    from plana3r_core.model import build_model
    from plana3r_core.options import ReconstructOptions

    (s,) = resolve("synthetic:1")
    r = evaluate_set(build_model("tiny"), s, with_baselines=False, options=ReconstructOptions(refine=False),
                     snaps=["off", "on"])  # fmt: skip
    names = [f"{MODEL}, snap off", f"{MODEL}, snap on"]
    assert list(r["methods"]) == names
    for n in names:
        room = r["methods"][n]["room"]
        assert room["pairs"] == 1 and room["planes_views"] == 1
        assert 0.0 <= room["RI"] <= 1.0 and room["VOI"] >= 0.0 and len(room["plane_recall"]) == 13
    assert "snap on" in format_room_table(r)


def test_eval_rejects_an_unknown_snap_mode() -> None:
    assert main(["eval", "--data", "synthetic:1", "--snap", "off,maybe"]) == 2
