"""Planar primitives: rectangles with a centre, an orientation and two half-extents.

A primitive's plane spans its local x/y axes R(q)·e_x, R(q)·e_y; its normal is R(q)·e_z and faces the
camera that predicted it.  Frames are OpenCV camera frames; a `Primitives` set records which frame it is
expressed in (`frame`: the index of the camera whose coordinates are used, 0 = view 1).
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import torch
from torch import Tensor

from plana3r_core.geometry import quat_mul, quat_normalize, quat_to_rotmat, rotmat_to_quat

LEVEL_LOW = 0  # grid of stride 16 (H/16 x W/16)
LEVEL_HIGH = 1  # grid of stride 8 (H/8 x W/8)


@dataclass
class Primitives:
    """A set of P rectangles.  All tensors share the leading dimension P and a device."""

    centers: Tensor  # [P, 3] metres
    quats: Tensor  # [P, 4] unit (w, x, y, z)
    radii: Tensor  # [P, 2] half-extents along local x, y (metres)
    view: Tensor  # [P] int64, source view index (0-based)
    cell: Tensor  # [P, 2] int64, (row, col) of the source grid cell
    level: Tensor  # [P] int64, LEVEL_LOW or LEVEL_HIGH
    frame: int = 0  # index of the camera frame the coordinates are in

    def __post_init__(self) -> None:
        P = self.centers.shape[0]
        expected = {
            "centers": (P, 3),
            "quats": (P, 4),
            "radii": (P, 2),
            "view": (P,),
            "cell": (P, 2),
            "level": (P,),
        }
        for name, shape in expected.items():
            got = tuple(getattr(self, name).shape)
            if got != shape:
                raise ValueError(f"Primitives.{name} has shape {got}, expected {shape}")

    def __len__(self) -> int:
        return self.centers.shape[0]

    @property
    def rotations(self) -> Tensor:
        """[P, 3, 3] rotation matrices (columns: local x axis, local y axis, normal)."""
        return quat_to_rotmat(self.quats)

    @property
    def normals(self) -> Tensor:
        """[P, 3] unit normals R(q)·e_z."""
        return self.rotations[..., 2]

    def _tensor_fields(self) -> list[str]:
        return [f.name for f in fields(self) if f.name != "frame"]

    def select(self, index: Tensor) -> Primitives:
        """Subset by boolean mask or integer index."""
        return replace(self, **{n: getattr(self, n)[index] for n in self._tensor_fields()})

    def to(self, device: torch.device | str) -> Primitives:
        return replace(self, **{n: getattr(self, n).to(device) for n in self._tensor_fields()})

    def detach(self) -> Primitives:
        return replace(self, **{n: getattr(self, n).detach() for n in self._tensor_fields()})

    def transformed(self, T_new_from_old: Tensor, new_frame: int) -> Primitives:
        """Express the primitives in another frame: c' = R c + t, q' = q_R ⊗ q."""
        R = T_new_from_old[:3, :3].to(self.centers)
        t = T_new_from_old[:3, 3].to(self.centers)
        q_R = rotmat_to_quat(R)
        return replace(
            self,
            centers=self.centers @ R.T + t,
            quats=quat_normalize(quat_mul(q_R.expand_as(self.quats), self.quats)),
            frame=new_frame,
        )

    @staticmethod
    def cat(items: list[Primitives]) -> Primitives:
        if not items:
            raise ValueError("Primitives.cat needs at least one set")
        frames = {p.frame for p in items}
        if len(frames) != 1:
            raise ValueError(f"cannot concatenate primitives in different frames {sorted(frames)}")
        names = items[0]._tensor_fields()
        return Primitives(**{n: torch.cat([getattr(p, n) for p in items]) for n in names}, frame=frames.pop())

    @staticmethod
    def empty(device: torch.device | str = "cpu", dtype: torch.dtype = torch.float32) -> Primitives:
        z = torch.zeros
        return Primitives(
            centers=z(0, 3, dtype=dtype, device=device),
            quats=z(0, 4, dtype=dtype, device=device),
            radii=z(0, 2, dtype=dtype, device=device),
            view=z(0, dtype=torch.long, device=device),
            cell=z(0, 2, dtype=torch.long, device=device),
            level=z(0, dtype=torch.long, device=device),
        )
