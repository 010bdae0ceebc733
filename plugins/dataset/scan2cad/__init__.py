"""Adapter for PointCLM's Scan2CAD multi-instance benchmark files (layout in ``layout.py``)."""

from . import stage  # noqa: F401  (registers load_scan2cad_pair)
