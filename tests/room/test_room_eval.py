"""The room rows of `plana3r eval --snap` (evaluation.room) on label images whose answer is known."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from plana3r_core.evaluation.floor import GtFloor
from plana3r_core.evaluation.room import floor_numbers, plane_numbers, summarise


def _view(labels: np.ndarray, depth: np.ndarray):
    return SimpleNamespace(labels=labels.astype(np.uint16), plane_depth=depth.astype(np.float32),
                           depth=depth.astype(np.float32))  # fmt: skip


def _gt() -> tuple[np.ndarray, np.ndarray]:
    labels = np.zeros((40, 60), np.int64)
    labels[:20, :30], labels[:20, 30:], labels[20:, :] = 1, 2, 3  # two walls, the floor below
    depth = np.full(labels.shape, 2.0)
    depth[20:] = np.linspace(1.5, 4.0, 20)[:, None]
    return labels, depth


def test_a_perfect_prediction_scores_perfectly_and_a_merged_one_does_not() -> None:
    gt, depth = _gt()
    good = plane_numbers(SimpleNamespace(views=[_view(gt, depth)]), gt, depth)
    assert good["RI"] == pytest.approx(1.0) and good["VOI"] == pytest.approx(0.0, abs=1e-9)
    assert good["SC"] == pytest.approx(1.0)
    np.testing.assert_allclose(good["plane_recall"][1:], 1.0)  # from 0.05 m on (float32 depth at 0 m)
    merged = np.where(gt == 2, 1, gt)  # the two walls as one plane
    bad = plane_numbers(SimpleNamespace(views=[_view(merged, depth + 0.2)]), gt, depth)
    assert bad["VOI"] == pytest.approx(0.5) and bad["SC"] < 0.9  # 1 bit over half the pixels
    assert bad["plane_recall"][2] == 0.0  # 0.2 m off: nothing within 0.1 m
    assert bad["plane_recall"][-1] == pytest.approx(1 / 3)  # at 0.6 m the floor; the walls' IoU is 0.5


def test_floor_numbers_count_the_instances_on_the_true_floor() -> None:
    gt, depth = _gt()
    pred = gt.copy()
    pred[20:, 40:] = 4  # the floor in two pieces
    planes = [SimpleNamespace(id=i, kind="floor" if i == 3 else "other", normal=np.array([0.0, -1.0, 0.0]))
              for i in (1, 2, 3, 4)]  # fmt: skip
    recon = SimpleNamespace(views=[_view(pred, depth)], planes=planes, gravity=None)
    mask = gt == 3
    out = floor_numbers(recon, GtFloor(np.array([0.0, -0.995, 0.0998]), 1.5, mask, float(mask.mean())))
    assert out["instances"] == 2 and out["found"] and out["real"]
    assert out["normal_deg"] == pytest.approx(np.degrees(np.arccos(0.995)), abs=0.05)
    s = summarise([{"floor": out, "planes": {}}])
    assert s["instances"] == 2 and s["floor_real"] == 1
