"""Checkpoint compatibility: published key -> shape table, published .pth format, safetensors, DUSt3R."""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
from pathlib import Path

import numpy as np
import pytest
import torch

from plana3r_core.model import (
    average_weights,
    build_model,
    init_from_dust3r,
    load_checkpoint,
    load_model,
    save_safetensors,
)
from plana3r_core.model import checkpoint as ckpt
from plana3r_core.model.configs import TINY, get_config
from plana3r_core.model.plana3r import Plana3R

DATA = Path(__file__).parent / "data"


def _meta_table(name: str) -> dict[str, tuple[int, ...]]:
    with torch.device("meta"):
        model = Plana3R(get_config(name))
    return {k: tuple(v.shape) for k, v in model.state_dict().items()}


@pytest.mark.parametrize("version", ["v1", "v2"])
def test_published_key_table(version: str) -> None:
    # The table was derived from the reference (§1.3, §2) by tests/model/data/make_published_keys.py.
    expected = {
        k: tuple(v) for k, v in json.loads((DATA / f"published_keys_{version}.json").read_text()).items()
    }
    got = _meta_table(f"plana3r-{version}")
    assert sorted(set(expected) - set(got)) == []
    assert sorted(set(got) - set(expected)) == []
    assert {k: v for k, v in got.items() if expected[k] != v} == {}
    n_params = sum(int(np.prod(s)) for s in got.values())
    assert 535e6 < n_params < 545e6  # ~540 M (reference §1.1 estimate)


def test_build_has_no_side_effects(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    handlers = list(logging.getLogger().handlers)
    model = build_model("tiny")
    assert list(tmp_path.iterdir()) == []
    assert logging.getLogger().handlers == handlers
    assert all(p.device.type == "cpu" for p in model.parameters())


def _images(seed: int = 0, B: int = 1) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    img1 = torch.rand(B, 3, 64, 96, generator=g) * 2 - 1
    img2 = torch.rand(B, 3, 64, 96, generator=g) * 2 - 1
    K = torch.tensor([[80.0, 0, 47.5], [0, 80.0, 31.5], [0, 0, 1]]).expand(B, 3, 3)
    return img1, img2, K


def _same_outputs(a: torch.nn.Module, b: torch.nn.Module) -> None:
    img1, img2, K = _images()
    with torch.no_grad():
        oa, ob = a(img1, img2, K, K), b(img1, img2, K, K)
    torch.testing.assert_close(oa["pose"]["T_1_from_2"], ob["pose"]["T_1_from_2"], rtol=0, atol=0)
    torch.testing.assert_close(
        oa["views"][1]["high"]["center"], ob["views"][1]["high"]["center"], rtol=0, atol=0
    )


def _random_tiny(seed: int) -> Plana3R:
    torch.manual_seed(seed)
    model = build_model("tiny").eval()
    with torch.no_grad():  # make every tensor non-default so a skipped key would show
        for p in model.parameters():
            p.add_(torch.randn_like(p) * 0.01)
    return model


def _optimizer_state(model: Plana3R) -> dict:
    """An AdamW state after one step, as croco_misc.save_model stores it (tensors, ints, float tuples)."""
    params = [model.plane_head.mlp_rot[1].bias]
    opt = torch.optim.AdamW(params, lr=1e-4, betas=(0.9, 0.95))
    params[0].grad = torch.ones_like(params[0])
    opt.step()
    params[0].grad = None
    return opt.state_dict()


@pytest.mark.parametrize("layout", ["training_dict", "bare", "ddp_prefix"])
def test_published_pth_round_trip(tmp_path: Path, layout: str) -> None:
    model = _random_tiny(1)
    state = {k: v.clone() for k, v in model.state_dict().items()}
    if layout == "training_dict":  # what the published training code writes (croco_misc.save_model)
        obj = {
            "model": state,
            "args": argparse.Namespace(lr=1.5e-4, model="Plana3rModel(...)", output_dir=Path("/tmp/x")),
            "epoch": 799,
            "best_so_far": np.float64(0.25),
            "optimizer": _optimizer_state(model),
        }
    elif layout == "bare":
        obj = state
    else:
        obj = {"model": {"module." + k: v for k, v in state.items()}}
    path = tmp_path / "plana3r_tiny.pth"
    torch.save(obj, path)
    loaded = load_checkpoint(path)  # config inferred from the key -> shape table
    assert loaded.config.name == "tiny"
    assert not loaded.training
    for k, v in state.items():
        assert torch.equal(loaded.state_dict()[k], v), k
    _same_outputs(model, loaded)
    assert load_checkpoint(path, name="tiny").config.name == "tiny"


class _Exploit:
    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_pickled_code_is_refused(tmp_path: Path) -> None:
    marker = tmp_path / "pwned"
    evil = _Exploit()
    evil.marker = marker
    path = tmp_path / "evil.pth"
    torch.save({"model": build_model("tiny").state_dict(), "args": evil}, path)
    with pytest.raises(ValueError, match="allow-list"):
        load_checkpoint(path)
    assert not marker.exists()


def test_strict_load_reports_mismatch(tmp_path: Path) -> None:
    state = build_model("tiny").state_dict()
    del state["encoder.mask_token"]  # unused by the forward, but a strict load needs it
    state["extra.weight"] = torch.zeros(1)
    path = tmp_path / "broken.pth"
    torch.save({"model": state}, path)
    with pytest.raises(ValueError, match=r"missing.*encoder\.mask_token.*unexpected.*extra\.weight"):
        load_checkpoint(path, name="tiny")
    with pytest.raises(ValueError, match="matches no registered model"):
        load_checkpoint(path)
    with pytest.raises(FileNotFoundError):
        load_checkpoint(tmp_path / "nope.pth")
    (tmp_path / "garbage.pth").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError):
        load_checkpoint(tmp_path / "garbage.pth")


def test_safetensors_round_trip(tmp_path: Path) -> None:
    model = _random_tiny(2)
    path = save_safetensors(model, tmp_path / "w" / "tiny.safetensors")
    loaded = load_checkpoint(path)
    assert loaded.config == model.config
    _same_outputs(model, loaded)


def test_file_config_wins_over_the_registry(tmp_path: Path) -> None:
    """Weights trained before `canonical_focal` existed (metric heads) keep running as trained, even when
    loaded under the registered name whose config now has a canonical focal length."""
    metric = Plana3R(dataclasses.replace(TINY, canonical_focal=None)).eval()
    path = save_safetensors(metric, tmp_path / "tiny.safetensors")
    for name in (None, "tiny"):
        loaded = load_checkpoint(path, name=name)
        assert loaded.config.canonical_focal is None
        _same_outputs(metric, loaded)
    canonical = save_safetensors(_random_tiny(5), tmp_path / "c.safetensors")
    assert load_checkpoint(canonical, name="tiny").config == TINY


def test_average_weights_is_the_mean() -> None:
    a, b = _random_tiny(6), _random_tiny(7)
    mean = average_weights([a, b])
    sa, sb = a.state_dict(), b.state_dict()
    for k, v in mean.state_dict().items():
        torch.testing.assert_close(v, (sa[k] + sb[k]) / 2)
    assert mean.config == a.config
    other = Plana3R(dataclasses.replace(TINY, canonical_focal=None))
    with pytest.raises(ValueError, match="another config"):
        average_weights([a, other])


def test_load_model_tiny(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    monkeypatch.setattr(ckpt, "TINY_WEIGHTS", tmp_path / "missing.safetensors")
    rng_before = torch.random.get_rng_state()
    with caplog.at_level(logging.WARNING):
        a = load_model("tiny")
    assert "UNTRAINED" in caplog.text
    assert torch.equal(torch.random.get_rng_state(), rng_before)  # seeded without touching the global RNG
    b = load_model("tiny")
    for (ka, va), (kb, vb) in zip(a.state_dict().items(), b.state_dict().items(), strict=True):
        assert ka == kb and torch.equal(va, vb)
    # shipped weights are used when present
    trained = _random_tiny(3)
    monkeypatch.setattr(ckpt, "TINY_WEIGHTS", save_safetensors(trained, tmp_path / "tiny.safetensors"))
    _same_outputs(trained, load_model("tiny"))
    assert load_model("tiny").backbone_autocast is None
    assert load_model("tiny", precision="bf16").backbone_autocast == torch.bfloat16
    with pytest.raises(ValueError, match="precision"):
        load_model("tiny", precision="fp8")
    with pytest.raises(ValueError, match="needs a checkpoint"):
        load_model("plana3r-v1")
    with pytest.raises(ValueError, match="unknown model"):
        load_model("plana3r-v9")


def _dust3r_state(model: Plana3R, with_dec2: bool) -> dict[str, torch.Tensor]:
    """A DUSt3R-style state dict (no `encoder.` prefix, DPT head keys of other shapes) of model's backbone."""
    src = {k: v.clone() for k, v in model.encoder.state_dict().items() if not k.startswith("downstream_head")}
    if not with_dec2:
        src = {k: v for k, v in src.items() if not k.startswith("dec_blocks2.")}
    src["downstream_head1.dpt.head.0.weight"] = torch.randn(7, 3)
    src["downstream_head1.proj.weight"] = torch.randn(5, 5)  # a different head size: skipped
    return src


@pytest.mark.parametrize("with_dec2", [True, False])
def test_init_from_dust3r(tmp_path: Path, with_dec2: bool) -> None:
    donor = _random_tiny(4)
    path = tmp_path / "DUSt3R_ViTLarge_BaseDecoder_512_dpt.pth"
    torch.save(
        {
            "model": _dust3r_state(donor, with_dec2),
            "args": argparse.Namespace(model="AsymmetricCroCo3DStereo"),
        },
        path,
    )
    model = build_model("tiny")
    head_before = model.plane_head.mlp_rot[0].weight.clone()
    loaded = init_from_dust3r(model, path)
    assert "encoder.enc_blocks.0.attn.qkv.weight" in loaded
    sd = model.state_dict()
    for k in donor.encoder.state_dict():
        if k.startswith("downstream_head"):
            continue
        source = (
            k
            if with_dec2 or not k.startswith("dec_blocks2.")
            else k.replace("dec_blocks2.", "dec_blocks.", 1)
        )
        assert torch.equal(sd["encoder." + k], donor.encoder.state_dict()[source]), k
    assert torch.equal(model.plane_head.mlp_rot[0].weight, head_before)  # heads untouched


def test_init_from_dust3r_rejects_incomplete(tmp_path: Path) -> None:
    src = _dust3r_state(_random_tiny(5), with_dec2=True)
    del src["enc_norm.weight"]
    path = tmp_path / "partial.pth"
    torch.save(src, path)
    with pytest.raises(ValueError, match="enc_norm.weight"):
        init_from_dust3r(build_model("tiny"), path)
