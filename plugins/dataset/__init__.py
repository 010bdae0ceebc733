"""Datasets: generated splits of synthetic robot-cell scans, an adapter for PointCLM's Scan2CAD
benchmark files, and a training-sample loader.

    synthetic/   generate.py (splits with difficulty tiers, cached by content), format.py (the
                 on-disk format, FORMAT.md), stage.py (source stage ``load_dataset_scene``)
    scan2cad/    source stage ``load_scan2cad_pair`` for PointCLM's ``dataNNNNN.npz`` files
    loader.py    numpy training samples (scene points, labels, model points, poses)

Importing this package registers the two source stages; the generator and the loader are
imported on use.
"""

from . import scan2cad, synthetic  # noqa: F401  (register load_scan2cad_pair, load_dataset_scene)
