"""Preprocessing stages: ``preprocess`` (clean, downsample, floor removal, oriented normals)."""

from . import preprocess  # noqa: F401  (registers the stage)
