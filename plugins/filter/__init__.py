"""Instance filtering and optimisation: ``filter_optimize`` (paper Section 3.4)."""

from . import filter_optimize  # noqa: F401  (registers the stage)
