"""Evaluation stages: registrations scored against ground truth (paper Section 4.1)."""

from . import metrics  # noqa: F401  (registers evaluate)
