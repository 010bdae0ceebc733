"""Export stages: registered instances as files for users and downstream tools."""

from . import scene  # noqa: F401  (registers export_scene)
