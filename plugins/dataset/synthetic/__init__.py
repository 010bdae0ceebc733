"""Synthetic datasets: splits of generated robot-cell scans with difficulty tiers (``generate``),
their on-disk format (``format``) and the source stage that feeds one scene to the pipeline
(``stage``). The package is the unit of the dataset's code hash: keep helpers that cannot change
a generated scene (loaders, benchmarks) outside it.
"""
