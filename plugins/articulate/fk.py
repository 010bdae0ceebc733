"""Forward kinematics of a URDF tree in numpy, batched over configurations."""

from __future__ import annotations

import numpy as np

from mrg_pipeline.artefacts import KinematicModel

_REVOLUTE, _PRISMATIC, _FIXED = 0, 1, 2
_KIND = {"revolute": _REVOLUTE, "continuous": _REVOLUTE, "prismatic": _PRISMATIC, "fixed": _FIXED}


class KinematicChain:
    """Link frames of a :class:`KinematicModel` as a function of its actuated joint values.

    ``chain(q)``: q (..., A) actuated joint values (rad, m) in ``model.actuated`` order ->
    (..., L, 4, 4) float64 every link's frame in the root frame. Mimic joints follow their leader;
    the loop runs over joints (a handful), every configuration of the batch at once. The fit calls
    it hundreds of times per instance on batches of one to a few dozen configurations, where
    numpy's per-call cost is a fraction of a tensor library's.
    """

    def __init__(self, model: KinematicModel) -> None:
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
        self.origins = np.asarray(model.joint_origins, np.float64).reshape(-1, 4, 4)
        self.axes = np.asarray(model.joint_axes, np.float64).reshape(-1, 3)
        skew = np.zeros((len(self.axes), 3, 3))
        skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = -self.axes[:, 2], self.axes[:, 1], -self.axes[:, 0]
        self.skew = skew - skew.transpose(0, 2, 1)
        self.skew_squared = self.skew @ self.skew

    def joint_values(self, q: np.ndarray) -> list[np.ndarray | None]:
        """Each joint's value (..., ) from the actuated values (..., A); None for a fixed joint."""
        values = []
        for source in self.sources:
            if source is None:
                values.append(None)
            else:
                column, multiplier, offset = source
                values.append(q[..., column] * multiplier + offset)
        return values

    def __call__(self, q: np.ndarray) -> np.ndarray:
        q = np.asarray(q, np.float64)
        batch = q.shape[:-1]
        frames: list[np.ndarray] = [np.broadcast_to(np.eye(4), batch + (4, 4))] * self.link_count
        for j, value in enumerate(self.joint_values(q)):
            local = self.origins[j] if value is None else self.origins[j] @ self._motion(j, value)
            frames[self.children[j]] = frames[self.parents[j]] @ local
        return np.stack(frames, axis=-3)

    def _motion(self, j: int, value: np.ndarray) -> np.ndarray:
        motion = np.tile(np.eye(4), value.shape + (1, 1))
        if self.kinds[j] == _REVOLUTE:
            s, c = np.sin(value)[..., None, None], np.cos(value)[..., None, None]
            motion[..., :3, :3] = np.eye(3) + s * self.skew[j] + (1 - c) * self.skew_squared[j]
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
