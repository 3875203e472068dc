"""Trainer: a step lowers the loss, render losses reach the heads, exact resume, DDP on 2 gloo processes."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from plana3r_core.data.cameras import CameraConfig
from plana3r_core.data.synthetic import SyntheticConfig
from plana3r_core.train.trainer import TrainConfig, Trainer, lr_at, swap_views, synthetic_batch

SMALL = SyntheticConfig(camera=dataclasses.replace(CameraConfig(), width=64, height=48))


def small_config(out: Path, **kw) -> TrainConfig:
    base = dict(
        out_dir=str(out), steps=4, batch_size=2, lr=1e-3, warmup_steps=1, epoch_steps=1000, val_every=0,
        ckpt_every=100, log_every=1, threads=1, device="cpu", data=SMALL,
    )  # fmt: skip
    base.update(kw)
    return TrainConfig(**base)


def test_lr_schedule_warmup_then_cosine() -> None:
    cfg = TrainConfig(out_dir="", steps=100, warmup_steps=10, lr=1.0, min_lr=0.0)
    assert lr_at(0, cfg) == pytest.approx(0.1)
    assert lr_at(9, cfg) == pytest.approx(1.0)
    assert lr_at(55, cfg) == pytest.approx(0.5)
    assert lr_at(100, cfg) == pytest.approx(0.0, abs=1e-12)
    assert all(lr_at(s, cfg) >= lr_at(s + 1, cfg) for s in range(10, 100))


def test_symmetrized_batch_swaps_views(tmp_path) -> None:
    cfg = small_config(tmp_path)
    b = synthetic_batch(0, cfg)
    assert b["rgb"].shape == (2, 2, 3, 48, 64)
    assert torch.equal(b["rgb"][1, 0], b["rgb"][0, 1]) and torch.equal(b["depth"][1, 1], b["depth"][0, 0])
    prod = b["T_1_from_2"][0].double() @ b["T_1_from_2"][1].double()
    assert torch.allclose(prod, torch.eye(4, dtype=torch.float64), atol=1e-5)
    assert torch.equal(swap_views(swap_views(b))["K"], b["K"])
    # different steps / ranks see different pairs
    assert not torch.equal(synthetic_batch(1, cfg)["rgb"], b["rgb"])
    assert not torch.equal(
        synthetic_batch(0, cfg, rank=1, world=2)["rgb"], synthetic_batch(0, cfg, 0, 2)["rgb"]
    )


def test_one_step_lowers_loss_on_fixed_batch(tmp_path) -> None:
    torch.manual_seed(0)
    tr = Trainer(small_config(tmp_path, lr=1e-5))
    batch = synthetic_batch(0, tr.cfg)
    with torch.no_grad():
        before, _ = tr.forward_loss(batch, render=False)
    rec = tr.train_step(batch)
    assert rec["loss"] == pytest.approx(float(before), rel=1e-5)
    with torch.no_grad():
        after, _ = tr.forward_loss(batch, render=False)
    assert float(after) < float(before)
    assert rec["grad_norm"] > 0 and tr.step == 1


def test_render_losses_backpropagate_to_plane_head(tmp_path) -> None:
    tr = Trainer(small_config(tmp_path, render_backend="reference", render_max_samples=1))
    batch = tr._to_device(synthetic_batch(0, tr.cfg))
    # train the head a little first so that primitives are in front of the camera and visible
    loss, terms = tr.forward_loss(batch, render=True)
    assert {"render_depth", "render_tv", "render_normal_l1", "render_normal_cos"} <= terms.keys()
    tr.model.zero_grad()
    terms["render_depth"].backward()
    g = tr.model.plane_head.mlp_radii[0].weight.grad
    assert g is not None and torch.isfinite(g).all()
    assert float(g.abs().max()) > 1e-8 and float((g != 0).float().mean()) > 0.01  # the loss reaches the head


def test_checkpoint_resume_is_bit_exact(tmp_path) -> None:
    a = Trainer(small_config(tmp_path / "a"))
    a.fit()
    b = Trainer(small_config(tmp_path / "b", max_steps_this_run=2))
    b.fit()
    assert b.step == 2 and (tmp_path / "b" / "checkpoint-last.pt").is_file()
    c = Trainer(small_config(tmp_path / "b"))
    assert c.maybe_resume() and c.step == 2
    c.fit()
    assert c.step == a.step == 4
    sa, sc = a.model.state_dict(), c.model.state_dict()
    assert all(torch.equal(sa[k], sc[k]) for k in sa)
    oa, oc = a.optimizer.state_dict()["state"], c.optimizer.state_dict()["state"]
    assert all(torch.equal(oa[i]["exp_avg_sq"], oc[i]["exp_avg_sq"]) for i in oa)
    steps = [json.loads(line)["step"] for line in (tmp_path / "b" / "metrics.jsonl").read_text().splitlines()]
    assert steps == [1, 2, 3, 4]


def test_checkpoints_record_the_model_config(tmp_path) -> None:
    """A training checkpoint loads with the config it was trained with, and a run is never resumed under
    another one (e.g. a run started before the canonical focal length, resumed after)."""
    from plana3r_core.model import load_checkpoint
    from plana3r_core.model.configs import TINY, config_to_json

    tr = Trainer(small_config(tmp_path / "run", steps=1))
    tr.fit()
    last = tmp_path / "run" / "checkpoint-last.pt"
    assert load_checkpoint(last, name="tiny").config == TINY
    st = torch.load(last, weights_only=True)
    st["model_config"] = config_to_json(dataclasses.replace(TINY, canonical_focal=None))
    torch.save(st, last)
    assert load_checkpoint(last, name="tiny").config.canonical_focal is None
    with pytest.raises(ValueError, match="canonical_focal"):
        Trainer(small_config(tmp_path / "run")).maybe_resume()


def test_worker_processes_give_the_same_batches(tmp_path) -> None:
    from plana3r_core.train.trainer import _batches

    cfg = small_config(tmp_path, workers=2)
    got = _batches(cfg, 1, 0, 1)
    for step in (1, 2, 3):
        b = next(got)
        assert torch.equal(b["rgb"], synthetic_batch(step, cfg)["rgb"])


def test_export_weights_load_with_model_loader(tmp_path) -> None:
    from plana3r_core.model import load_checkpoint

    w = tmp_path / "tiny.safetensors"
    tr = Trainer(small_config(tmp_path / "run", steps=1, export_weights=str(w)))
    tr.fit()
    m = load_checkpoint(w, name="tiny")
    sd = tr.model.state_dict()
    assert all(torch.equal(v, sd[k]) for k, v in m.state_dict().items())
    # and a new run can start from them (e.g. weights brought back from a GPU run)
    tr2 = Trainer(small_config(tmp_path / "run2", init_weights=str(w)))
    assert all(torch.equal(v, sd[k]) for k, v in tr2.model.state_dict().items())


def test_init_from_dust3r_checkpoint(tmp_path) -> None:
    """--init-dust3r: a DUSt3R-layout file (backbone keys without `encoder.`) seeds the backbone."""
    from plana3r_core.model import build_model

    torch.manual_seed(123)
    donor = build_model("tiny").encoder.state_dict()
    path = tmp_path / "dust3r.pth"
    torch.save({"model": donor}, path)
    tr = Trainer(small_config(tmp_path / "run", init_dust3r=str(path)))
    got = tr.model.encoder.state_dict()
    assert all(torch.equal(got[k], v) for k, v in donor.items())


def test_ddp_two_gloo_processes(tmp_path) -> None:
    worker = Path(__file__).with_name("ddp_worker.py")
    env = dict(os.environ, OMP_NUM_THREADS="1")
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
           str(worker), str(tmp_path)]  # fmt: skip
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)  # fmt: skip
    try:
        _, err = proc.communicate(timeout=180)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)  # the launcher and both workers
        proc.communicate()
        pytest.fail("DDP run did not finish in 180 s")
    assert proc.returncode == 0, err[-3000:]
    res = [json.loads((tmp_path / f"rank{k}.json").read_text()) for k in range(2)]
    assert res[0]["world"] == res[1]["world"] == 2
    assert res[0]["checksum"] == res[1]["checksum"]  # gradients were all-reduced: identical weights
    assert res[0]["checksum"] != res[0]["init_checksum"]
    assert res[0]["first_seed"] != res[1]["first_seed"]  # each rank trains on its own pairs
    assert (tmp_path / "run" / "checkpoint-last.pt").is_file()


def test_real_mix_resume_is_bit_exact(tmp_path) -> None:
    """Batches mixing synthetic and packed real pairs: deterministic by step, and a resumed run ends
    bit-identical to an uninterrupted one."""
    from plana3r_core.data.realpack import pack_training_split

    from .real_fixture import make_real_root

    pack = tmp_path / "real.npz"
    pack_training_split(make_real_root(tmp_path / "real", images=True, holo_frames=8), pack, 64, 48)
    kw = dict(batch_size=4, real_data=str(pack), real_pairs=1)
    b = synthetic_batch(3, small_config(tmp_path / "x", **kw))
    assert b["rgb"].shape == (4, 2, 3, 48, 64)
    assert int(b["seed"][0]) >= 0 and int(b["seed"][1]) < 0  # one synthetic and one real pair (+ swapped)
    assert torch.equal(b["rgb"], synthetic_batch(3, small_config(tmp_path / "y", **kw))["rgb"])
    a = Trainer(small_config(tmp_path / "a", **kw))
    a.fit()
    r = Trainer(small_config(tmp_path / "b", max_steps_this_run=2, **kw))
    r.fit()
    c = Trainer(small_config(tmp_path / "b", **kw))
    assert c.maybe_resume() and c.step == 2
    c.fit()
    sa, sc = a.model.state_dict(), c.model.state_dict()
    assert all(torch.equal(sa[k], sc[k]) for k in sa)
    rec = [json.loads(x) for x in (tmp_path / "a" / "metrics.jsonl").read_text().splitlines()]
    assert all(x["depth_si"] > 0 and x["depth_log"] > 0 for x in rec)


def test_sigterm_checkpoints_and_stops_cleanly(tmp_path) -> None:
    """SIGTERM to a running `plana3r train`: the step in progress finishes, checkpoint-last.pt is written, the
    process exits 0 (how a background run is stopped at the end of a stretch of work)."""
    import time

    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "plana3r_cli", "train", "--out", str(out), "--steps", "100000",
           "--batch-size", "2", "--width", "64", "--height", "48", "--warmup-steps", "1", "--val-every", "0",
           "--ckpt-every", "100000", "--log-every", "1", "--threads", "1", "--device", "cpu",
           "--no-render-epochs", "1"]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 600
        while not (out / "metrics.jsonl").is_file() and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.5)
        assert proc.poll() is None, "training ended before it was stopped"
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=300) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
    st = torch.load(out / "checkpoint-last.pt", weights_only=True)
    logged = [json.loads(x)["step"] for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert 1 <= st["step"] < 100000 and st["step"] == logged[-1]
