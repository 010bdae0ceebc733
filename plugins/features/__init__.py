"""Feature matching stages: ``fpfh_matching`` (FPFH descriptors + multi-instance matching)."""

from . import fpfh  # noqa: F401  (registers the stage)
