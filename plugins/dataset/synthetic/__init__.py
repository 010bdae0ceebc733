"""Synthetic datasets: splits of generated robot-cell scans with difficulty tiers (``generate``),
their on-disk format (``format``) and the source stage that feeds one scene to the pipeline
(``stage``). The dataset's code hash covers ``generate`` and what it imports (``stage`` names it
as a code dependency): a helper it does not import cannot regenerate a dataset.
"""
