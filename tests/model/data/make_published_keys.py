"""Writes published_keys_v1.json / published_keys_v2.json: the key -> shape table of the published Plana3R
state dicts, derived by hand from the project's reference notes on the published model (plana3r_model.md
§1.3 and §2; NOT from our model code, so the test comparing the two can fail).
Run: .venv/bin/python tests/model/data/make_published_keys.py

Sources of every number (reference section):
  encoder ViT-L: 1024 wide, 24 blocks, MLP 4x, qkv bias, patch 16 conv 3->1024 (§1.2, §2.1)
  decoders: 768 wide, 12 blocks each, MLP 4x, cross-attention projq/k/v + proj, norm1/2/3 + norm_y (§1.3,
  §2.2)
  mask_token (1, 1, 768); decoder_embed 1024->768; downstream_head1/2.proj 768 -> (3+1)*16^2 (§1.3)
  upsample_head.conv_trans1: ConvTranspose2d 768->768 k3 (weight [in, out, k, k]) (§1.3, §2.3)
  plane_head: mlp_center_depth/mlp_radii = Linear(768,512), ReLU, Linear(512,{1,2}), ReLU; mlp_rot =
    Linear(768,512), Linear(512,4) (§2.4)
  camera_head: mlp_pose_rot/mlp_pose_trans = Linear(768,512), ReLU, Linear(512,512), ReLU; fc_rot 512->4,
    fc_trans 512->3 (§2.7)
  v2: camera_head_fov.mlp_fov like the pose MLPs + fc_fov 512->2 (§2.8); points3d_head.mlp_pts3d =
    Linear(768,512), ReLU, Linear(512, 4*16^2) (§2.9)
"""

from __future__ import annotations

import json
from pathlib import Path

E, ED, D, DD, HID, P = 1024, 24, 768, 12, 512, 16


def linear(prefix: str, n_in: int, n_out: int) -> dict[str, list[int]]:
    return {f"{prefix}.weight": [n_out, n_in], f"{prefix}.bias": [n_out]}


def norm(prefix: str, n: int) -> dict[str, list[int]]:
    return {f"{prefix}.weight": [n], f"{prefix}.bias": [n]}


def table(v2: bool) -> dict[str, list[int]]:
    t: dict[str, list[int]] = {}
    t["encoder.patch_embed.proj.weight"] = [E, 3, P, P]
    t["encoder.patch_embed.proj.bias"] = [E]
    t["encoder.mask_token"] = [1, 1, D]
    for i in range(ED):
        b = f"encoder.enc_blocks.{i}"
        t |= norm(f"{b}.norm1", E) | linear(f"{b}.attn.qkv", E, 3 * E) | linear(f"{b}.attn.proj", E, E)
        t |= norm(f"{b}.norm2", E) | linear(f"{b}.mlp.fc1", E, 4 * E) | linear(f"{b}.mlp.fc2", 4 * E, E)
    t |= norm("encoder.enc_norm", E)
    t |= linear("encoder.decoder_embed", E, D)
    for blocks in ("dec_blocks", "dec_blocks2"):
        for i in range(DD):
            b = f"encoder.{blocks}.{i}"
            t |= norm(f"{b}.norm1", D) | linear(f"{b}.attn.qkv", D, 3 * D) | linear(f"{b}.attn.proj", D, D)
            for proj in ("projq", "projk", "projv", "proj"):
                t |= linear(f"{b}.cross_attn.{proj}", D, D)
            t |= norm(f"{b}.norm2", D) | norm(f"{b}.norm3", D) | norm(f"{b}.norm_y", D)
            t |= linear(f"{b}.mlp.fc1", D, 4 * D) | linear(f"{b}.mlp.fc2", 4 * D, D)
    t |= norm("encoder.dec_norm", D)
    t |= linear("encoder.downstream_head1.proj", D, 4 * P * P) | linear(
        "encoder.downstream_head2.proj", D, 4 * P * P
    )
    t["upsample_head.conv_trans1.weight"] = [D, D, 3, 3]
    t["upsample_head.conv_trans1.bias"] = [D]
    t |= linear("plane_head.mlp_center_depth.0", D, HID) | linear("plane_head.mlp_center_depth.2", HID, 1)
    t |= linear("plane_head.mlp_radii.0", D, HID) | linear("plane_head.mlp_radii.2", HID, 2)
    t |= linear("plane_head.mlp_rot.0", D, HID) | linear("plane_head.mlp_rot.1", HID, 4)
    for branch in ("mlp_pose_rot", "mlp_pose_trans"):
        t |= linear(f"camera_head.{branch}.0", D, HID) | linear(f"camera_head.{branch}.2", HID, HID)
    t |= linear("camera_head.fc_rot", HID, 4) | linear("camera_head.fc_trans", HID, 3)
    if v2:
        t |= linear("camera_head_fov.mlp_fov.0", D, HID) | linear("camera_head_fov.mlp_fov.2", HID, HID)
        t |= linear("camera_head_fov.fc_fov", HID, 2)
        t |= linear("points3d_head.mlp_pts3d.0", D, HID) | linear("points3d_head.mlp_pts3d.2", HID, 4 * P * P)
    return t


if __name__ == "__main__":
    here = Path(__file__).parent
    for name, v2 in (("v1", False), ("v2", True)):
        t = table(v2)
        n = sum(int(__import__("math").prod(s)) for s in t.values())
        (here / f"published_keys_{name}.json").write_text(json.dumps(t, indent=0) + "\n")
        print(f"{name}: {len(t)} keys, {n / 1e6:.2f} M parameters")
