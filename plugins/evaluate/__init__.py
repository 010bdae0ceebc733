"""Evaluation stages: registrations scored against ground truth (paper Section 4.1)."""
