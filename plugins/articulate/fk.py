"""Forward kinematics of a URDF tree in torch, batched over configurations."""

from __future__ import annotations

import numpy as np
import torch

from mrg_pipeline.artefacts import KinematicModel

_REVOLUTE, _PRISMATIC, _FIXED = 0, 1, 2
_KIND = {"revolute": _REVOLUTE, "continuous": _REVOLUTE, "prismatic": _PRISMATIC, "fixed": _FIXED}


class KinematicChain(torch.nn.Module):
    """Link frames of a :class:`KinematicModel` as a function of its actuated joint values.

    ``forward(q)``: q (..., A) actuated joint values (rad, m) in ``model.actuated`` order ->
    (..., L, 4, 4) every link's frame in the root frame. Mimic joints follow their leader;
    the loop runs over joints (a handful), every configuration of the batch at once.
    """

    def __init__(self, model: KinematicModel, dtype: torch.dtype = torch.float64) -> None:
        super().__init__()
        self.link_count = len(model.link_names)
        self.kinds = [_KIND[t] for t in model.joint_types]
        self.parents = [int(p) for p in model.joint_parent]
        self.children = [int(c) for c in model.joint_child]
        actuated = [int(a) for a in model.actuated]
        # where each joint's value comes from: its own column of q, or a leader's column (mimic)
        column = {j: i for i, j in enumerate(actuated)}
        self.sources = []
        for j, leader in enumerate(model.joint_mimic):
            if j in column:
                self.sources.append((column[j], 1.0, 0.0))
            elif leader >= 0 and int(leader) in column and self.kinds[j] != _FIXED:
                self.sources.append((column[int(leader)], float(model.mimic_multiplier[j]),
                                     float(model.mimic_offset[j])))
            else:
                self.sources.append(None)
        self.register_buffer("origins", torch.as_tensor(model.joint_origins, dtype=dtype))
        self.register_buffer("axes", torch.as_tensor(model.joint_axes, dtype=dtype))
        axes = self.axes
        skew = torch.zeros(len(axes), 3, 3, dtype=dtype)
        if len(axes):
            skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = -axes[:, 2], axes[:, 1], -axes[:, 0]
            skew = skew - skew.transpose(1, 2)
        self.register_buffer("skew", skew)

    def joint_values(self, q: torch.Tensor) -> list[torch.Tensor | None]:
        """Each joint's value (..., ) from the actuated values (..., A); None for a fixed joint."""
        values = []
        for source in self.sources:
            if source is None:
                values.append(None)
            else:
                column, multiplier, offset = source
                values.append(q[..., column] * multiplier + offset)
        return values

    def forward(self, q: torch.Tensor) -> torch.Tensor:
        batch = q.shape[:-1]
        eye = torch.eye(4, dtype=self.origins.dtype).expand(*batch, 4, 4)
        frames: list[torch.Tensor] = [eye] * self.link_count
        for j, value in enumerate(self.joint_values(q)):
            local = self.origins[j].expand(*batch, 4, 4)
            if value is not None:
                local = local @ self._motion(j, value)
            frames[self.children[j]] = frames[self.parents[j]] @ local
        return torch.stack(frames, dim=-3)

    def _motion(self, j: int, value: torch.Tensor) -> torch.Tensor:
        batch = value.shape
        motion = torch.eye(4, dtype=self.origins.dtype).repeat(*batch, 1, 1)
        if self.kinds[j] == _REVOLUTE:
            k = self.skew[j]
            s, c = torch.sin(value)[..., None, None], torch.cos(value)[..., None, None]
            motion[..., :3, :3] = torch.eye(3, dtype=k.dtype) + s * k + (1 - c) * (k @ k)
        elif self.kinds[j] == _PRISMATIC:
            motion[..., :3, 3] = value[..., None] * self.axes[j]
        return motion


def moved_by(model: KinematicModel) -> np.ndarray:
    """(L, A) bool: which actuated joints (``model.actuated`` order) move each link, mimic followers
    counted for their leader."""
    links, actuated = len(model.link_names), [int(a) for a in model.actuated]
    column = {j: i for i, j in enumerate(actuated)}
    mask = np.zeros((links, len(actuated)), bool)
    for j in range(len(model.joint_names)):  # tree order: a parent's row is final before its children
        row = mask[model.joint_parent[j]].copy()
        leader = j if j in column else int(model.joint_mimic[j])
        if leader in column and model.joint_types[j] != "fixed":
            row[column[leader]] = True
        mask[model.joint_child[j]] = row
    return mask
