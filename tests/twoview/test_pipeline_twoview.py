"""The two-view stage inside `pipeline.reconstruct`: pose source, re-registration, chaining, result.json."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from plana3r_core.export.summary import build_summary
from plana3r_core.metrics import relative_pose_error
from plana3r_core.model import build_model
from plana3r_core.options import ReconstructOptions
from plana3r_core.pipeline import reconstruct


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return build_model("tiny").eval()  # untrained: its pose is arbitrary, the matches' is not


def test_pose_from_matches_and_reregistration(model, synthetic_pairs) -> None:
    p = synthetic_pairs[0]
    net = reconstruct(p["images"], p["K"], model, ReconstructOptions(pose="network", refine=False))
    auto = reconstruct(p["images"], p["K"], model, ReconstructOptions(pose="auto", refine=False))
    tv = auto.views[1].extras["twoview"]
    assert tv["pose_source"] == "matches" and tv["inliers"] >= 20 and tv["scale_m"] > 0
    assert net.views[1].extras["twoview"]["pose_source"] == "network"
    e = relative_pose_error(auto.views[1].T_1_from_k, p["T_1_from_2"])
    assert e.rotation_deg < 0.5 and e.translation_angle_deg < 3.0
    assert not np.allclose(auto.views[1].T_1_from_k, net.views[1].T_1_from_k, atol=1e-3)
    # view 2's primitives moved with its pose: rendered into camera 2 they look exactly as before
    diff = np.abs(auto.views[1].depth - net.views[1].depth)  # float32 round-off can flip edge pixels
    assert np.median(diff) < 1e-5 and np.mean(diff > 1e-3) < 0.01
    np.testing.assert_array_equal(auto.views[0].depth, net.views[0].depth)
    c2 = auto.primitives.select(auto.primitives.view == 1).centers.double()
    c2_net = net.primitives.select(net.primitives.view == 1).centers.double()
    T = torch.from_numpy(auto.views[1].T_1_from_k @ np.linalg.inv(net.views[1].T_1_from_k))
    torch.testing.assert_close(c2, c2_net @ T[:3, :3].T + T[:3, 3], atol=1e-4, rtol=0)
    for key in ("match", "pose", "scale"):
        assert auto.timings_ms[key] > 0 and key not in net.timings_ms
    s = build_summary(auto)
    assert s.views[0].twoview is None and s.views[1].twoview.pose_source == "matches"
    assert s.views[1].twoview.scale_confidence is not None
    assert '"pose_source":"matches"' in s.model_dump_json()


def test_refinement_runs_in_the_pipeline_and_is_deterministic(model, synthetic_pairs) -> None:
    """With the untrained network's primitives the refinement lowers its loss and moves the planes on one of
    the two pairs and keeps the network's primitives on the other (refine.py's rule). Which pair it is depends
    on the machine's floating point (AVX2: pair 1, AVX-512: pair 0, as measured), so both are run; every run
    is deterministic."""
    on = ReconstructOptions(refine=True)
    moved = []
    for p in synthetic_pairs[:2]:
        calls: list[tuple[str, float]] = []
        a = reconstruct(p["images"], p["K"], model, on, lambda s, f, calls=calls: calls.append((s, f)))
        b = reconstruct(p["images"], p["K"], model, on)
        off = reconstruct(p["images"], p["K"], model, ReconstructOptions())  # the default: no refinement
        assert a.timings_ms["refine"] > 0 and "refine" not in off.timings_ms
        moved.append(not np.array_equal(a.views[0].depth, off.views[0].depth))  # the planes moved
        np.testing.assert_array_equal(a.views[0].depth, b.views[0].depth)
        np.testing.assert_array_equal(a.views[1].T_1_from_k, b.views[1].T_1_from_k)
        fr = [f for s, f in calls if s == "twoview"]
        assert fr == sorted(fr) and fr[-1] == 1.0
    assert any(moved), moved


def test_three_views_chain_the_pair_poses(model, synthetic_pairs) -> None:
    p = synthetic_pairs[0]
    images = [p["images"][0], p["images"][1], p["images"][0]]  # back to the first camera
    r = reconstruct(images, [p["K"][0], p["K"][1], p["K"][0]], model, ReconstructOptions(refine=False))
    assert [v.extras["twoview"]["pose_source"] for v in r.views[1:]] == ["matches", "matches"]
    e = relative_pose_error(r.views[2].T_1_from_k, np.eye(4))  # camera 3 = camera 1
    assert e.rotation_deg < 0.5
    assert e.translation_m < 0.05 * np.linalg.norm(p["T_1_from_2"][:3, 3]) + 0.02


def test_featureless_photos_keep_the_network_pose(model) -> None:
    images = [np.full((120, 160, 3), 90, np.uint8), np.full((120, 160, 3), 200, np.uint8)]
    K = np.array([[150.0, 0, 79.5], [0, 150.0, 59.5], [0, 0, 1]])
    auto = reconstruct(images, [K, K], model, ReconstructOptions())
    net = reconstruct(images, [K, K], model, ReconstructOptions(pose="network", refine=False))
    assert auto.views[1].extras["twoview"]["pose_source"] == "network"
    np.testing.assert_array_equal(auto.views[1].T_1_from_k, net.views[1].T_1_from_k)
    np.testing.assert_array_equal(auto.views[0].depth, net.views[0].depth)  # no refinement without matches
    assert build_summary(auto).views[1].twoview.matches == 0


def test_options_are_validated() -> None:
    with pytest.raises(ValueError, match="pose"):
        ReconstructOptions(pose="sift")
    assert ReconstructOptions().pose == "auto" and ReconstructOptions().refine is False
