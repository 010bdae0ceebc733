"""The mountings of the model the network is run with: upright only, upright and hung upside down,
or the six axis-aligned ones."""

from __future__ import annotations

import numpy as np

ORIENTATIONS = ("upright", "inverted", "axes")


def model_orientations(orientations: str) -> np.ndarray:
    """(R, 3, 3) rotations applied to the model before matching: the identity for "upright"; for
    "inverted" the identity and the half turn about x that hangs the model from a ceiling (its -z
    up); for "axes" the six rotations that turn the model's +z, -z, +y, -y, +x, -x axis up (onto
    +z), identity first: a robot on a wall has its base axis horizontal. The turn about the
    vertical is left to the network (it learnt every yaw)."""
    if orientations not in ORIENTATIONS:
        raise ValueError(f"mrg_matching.orientations must be one of {ORIENTATIONS}, got {orientations!r}")
    upright = np.eye(3)[None]
    if orientations == "upright":
        return upright
    turns = [
        [[1, 0, 0], [0, -1, 0], [0, 0, -1]],   # -z up (upside down)
        [[1, 0, 0], [0, 0, -1], [0, 1, 0]],    # +y up
        [[1, 0, 0], [0, 0, 1], [0, -1, 0]],    # -y up
        [[0, 0, -1], [0, 1, 0], [1, 0, 0]],    # +x up
        [[0, 0, 1], [0, 1, 0], [-1, 0, 0]],    # -x up
    ]
    if orientations == "inverted":
        return np.concatenate([upright, np.asarray(turns[:1], np.float64)])
    return np.concatenate([upright, np.asarray(turns, np.float64)])
