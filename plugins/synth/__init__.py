"""Synthetic test data: robot CAD models posed from URDFs, procedural cells, simulated TLS scans.

Modules: ``robots`` (URDF -> posed mesh), ``cell`` (layout), ``scanner`` (ray-cast
survey), ``demo`` (one call: ``make_demo_scene(DemoConfig())``). Nothing is
imported here so that ``import plugins`` stays cheap.
"""
