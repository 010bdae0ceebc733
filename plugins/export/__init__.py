"""Export stages: registered instances as files for users, simulators, viewers and downstream tools.

``export_scene`` (instances.json/csv, scene.glb, residual.ply), ``export_sim`` (scene.xml MJCF,
model.stl, scene.mcap for Foxglove) and ``report`` (top.png, perspective.png, report.md).
"""
