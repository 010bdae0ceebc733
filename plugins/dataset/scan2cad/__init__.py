"""Adapter for PointCLM's Scan2CAD multi-instance benchmark files (layout in ``layout.py``)."""
