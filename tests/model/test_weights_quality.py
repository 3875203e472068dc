"""The shipped `tiny` weights are trained: on held-out synthetic pairs (seeds HELDOUT_SEED_BASE + i, never
drawn in training), through the product pipeline (`plana3r eval`'s `evaluate_set`), the model must beat the
baselines of the same run by a margin:

* metric depth: AbsRel <= 0.75 x that of the constant-depth baseline (the set's median GT depth, an oracle
  scale), and delta < 1.25 at least 0.05 above it;
* relative rotation: mean error <= 0.8 x that of "no motion" (the identity pose).

Measured on the first 12 held-out pairs (commit of this test, 2026-12-17): shipped run-4 weights AbsRel 0.234
vs 0.521 (ratio 0.45), delta1 0.535 vs 0.372, rotation mean 11.3 deg vs 31.5 deg (ratio 0.36); a randomly
initialised tiny AbsRel 0.818 (ratio 1.57), delta1 0.036, rotation mean 35.8 deg (ratio 1.14). The second
test runs the same check on a random initialisation and requires it to fail, so the margin cannot drift to
something an untrained network passes. (Plane segmentation is not used: a random network's RI, 0.57, also
beats the one-label baseline's 0.29.)
"""

from __future__ import annotations

from dataclasses import dataclass

import pytest
import torch

from plana3r_core.evaluation.evaluate import MODEL, TRIVIAL, evaluate_set
from plana3r_core.evaluation.pairs import EvalPair, resolve
from plana3r_core.model import Plana3R, get_config, load_model

N_PAIRS = 6
DEPTH_RATIO = 0.75  # model AbsRel / constant-depth AbsRel
DELTA1_GAIN = 0.05
ROTATION_RATIO = 0.8  # model mean rotation error / identity's

pytestmark = pytest.mark.slow


@dataclass
class _Pairs:
    """Held-out pairs generated once and shared by both tests (evaluate_set reads name, len, iteration)."""

    name: str
    description: str
    pairs: list[EvalPair]

    def __len__(self) -> int:
        return len(self.pairs)

    def __iter__(self):
        return iter(self.pairs)


@pytest.fixture(scope="module")
def held_out() -> _Pairs:
    (s,) = resolve(f"synthetic:{N_PAIRS}")
    return _Pairs(s.name, s.description, list(s))


def shortfalls(result: dict) -> list[str]:
    """What keeps a result from looking trained (empty = it passes)."""
    m, base = result["methods"][MODEL], result["methods"][TRIVIAL]
    out = []
    if m["failures"]:
        out.append(f"{m['failures']} failed reconstructions")
    md, bd = m["depth"], base["depth"]
    if not md["abs_rel"] <= DEPTH_RATIO * bd["abs_rel"]:
        out.append(f"depth AbsRel {md['abs_rel']:.3f} vs constant depth {bd['abs_rel']:.3f}")
    if not md["delta1"] >= bd["delta1"] + DELTA1_GAIN:
        out.append(f"delta1 {md['delta1']:.3f} vs constant depth {bd['delta1']:.3f}")
    mr, br = m["pose"]["rotation_mean_deg"], base["pose"]["rotation_mean_deg"]
    if not mr <= ROTATION_RATIO * br:
        out.append(f"rotation mean {mr:.1f} deg vs no motion {br:.1f} deg")
    return out


def test_shipped_tiny_beats_the_baselines(held_out: _Pairs) -> None:
    result = evaluate_set(load_model("tiny"), held_out)
    assert result["pairs"] == N_PAIRS
    assert shortfalls(result) == []


def test_an_untrained_tiny_fails_the_same_check(held_out: _Pairs) -> None:
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        model = Plana3R(get_config("tiny")).eval()
    result = evaluate_set(model, held_out)
    assert shortfalls(result), "a randomly initialised model passed the quality check"
