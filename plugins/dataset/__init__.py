"""Datasets: generated splits of synthetic robot-cell scans, an adapter for PointCLM's Scan2CAD
benchmark files, and a training-sample loader.

    synthetic/   generate.py (splits with difficulty tiers, cached by content), format.py (the
                 on-disk format, FORMAT.md), load_scene.py (source stage ``load_dataset_scene``)
    scan2cad/    source stage ``load_scan2cad_pair`` for PointCLM's ``dataNNNNN.npz`` files
    loader.py    numpy training samples (scene points, labels, model points, poses)

The two source stages register through plugins/__init__.py's STAGE_MODULES; the generator and
the loader are imported on use.
"""
