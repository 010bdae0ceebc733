"""Synthetic datasets: splits of generated robot-cell scans with difficulty tiers (``generate``),
their on-disk format (``format``) and the source stage that feeds one scene to the pipeline
(``load_scene``). The dataset's code hash covers ``generate`` and what it imports (``load_scene`` names it
as a code dependency): a helper it does not import cannot regenerate a dataset.
"""
