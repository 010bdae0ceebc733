"""Source stage ``load_scan2cad_pair``: one pair of PointCLM's Scan2CAD benchmark as pipeline input.

Ports: ``scene``, ``model``, ``ground_truth`` (as ``load_inputs``, so the learning-free pipeline
runs on it unchanged) plus ``model_points`` (the CAD samples as a PointCloud) and
``correspondences`` (PointCLM's putative matches, empty without a correspondence file). The
correspondences index ``model_points`` and ``scene`` of the file as given, not the preprocessed
clouds: to run an estimator on them, wire it to ``input.correspondences``, ``input.model_points``
and ``input.scene`` (see plugins/dataset/FORMAT.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mrg_pipeline.artefacts import Correspondences, GroundTruth, PointCloud, TriangleMesh
from mrg_pipeline.registry import non_key, stage

from .layout import pair_index_from_name, read_correspondences, read_pair


@dataclass
class Scan2CadPairConfig:
    # Both files enter the cache key by content (source files), not by path.
    pair_file: str = non_key("")             # <root>/dataNNNNN.npz
    correspondences_file: str = non_key("")  # optional: correspondence_topk_score_5cm.npy
    pair_index: int = -1      # row of correspondences_file; -1 = the NNNNN of pair_file's name
    model_name: str = "cad"   # instance names in exports (cad_01, ...)
    allow_pickle: bool = False  # a correspondence file saved as an object array needs it (runs pickle)
    # Not read: what exports record as the model's origin (export.model_path is ${input.model});
    # the yaml sets it to pair_file, which holds the model.
    model: str = non_key("")


@stage(
    "load_scan2cad_pair", version="1",
    inputs={},
    outputs={"scene": PointCloud, "model": TriangleMesh, "ground_truth": GroundTruth,
             "model_points": PointCloud, "correspondences": Correspondences},
    config=Scan2CadPairConfig,
    source_files=("pair_file", "correspondences_file"),
)
def load_scan2cad_pair(config: Scan2CadPairConfig) -> dict:
    """Read one pair: scene (N points), model (M points, no faces), K ground-truth poses (visible
    fraction unknown: NaN) and, when given, C putative correspondences (score 1: PointCLM stores none)."""
    if not config.pair_file:
        raise ValueError("load_scan2cad_pair: pair_file is empty; set input.pair_file=<root>/dataNNNNN.npz")
    pair = read_pair(config.pair_file)
    scene = PointCloud(pair.scan.astype(np.float32))
    model_points = PointCloud(pair.shape.astype(np.float32))
    if config.correspondences_file:
        index = config.pair_index if config.pair_index >= 0 else pair_index_from_name(config.pair_file)
        rows = read_correspondences(config.correspondences_file, index, config.allow_pickle)
        if len(rows) and (rows[:, 0].max() >= len(pair.shape) or rows[:, 1].max() >= len(pair.scan)
                          or rows.min() < 0):
            raise ValueError(
                f"{config.correspondences_file} row {index} indexes beyond {config.pair_file} ({len(pair.shape)} "
                f"model, {len(pair.scan)} scan points): PointCLM's correspondences belong to the feature-extracted "
                "files (extract_feature.py --save_root), not to make_scan2cad.py's output; point pair_file there, "
                "or check pair_index")
        correspondences = Correspondences(rows[:, 0], rows[:, 1], np.ones(len(rows), np.float32))
    else:
        correspondences = Correspondences(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.float32))
    return {
        "scene": scene,
        "model": TriangleMesh(model_points.points, name=config.model_name),
        "ground_truth": GroundTruth(pair.trans, np.full(len(pair.trans), np.nan)),
        "model_points": model_points,
        "correspondences": correspondences,
    }
