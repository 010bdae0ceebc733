"""Preprocessing stages: ``preprocess`` (clean, downsample, floor removal, oriented normals)."""
