"""Source stage ``load_dataset_scene``: one scene of a generated dataset, as the pipeline's input node.

Produces the same ports as ``load_inputs`` (scene, model, ground_truth), so ``input=dataset_scene``
swaps it in without touching any other node.
"""

from __future__ import annotations

from dataclasses import dataclass

from mrg_pipeline.artefacts import GroundTruth, PointCloud, TriangleMesh
from mrg_pipeline.registry import non_key, stage

from .format import read_scene_file, scene_path


@dataclass
class DatasetSceneConfig:
    # Every field is out of the cache key: the key is the content hash of `scene_file` (a source
    # file), so a scene keeps its cached downstream results when the dataset folder moves.
    root: str = non_key("")        # dataset root (the folder holding index.json)
    split: str = non_key("test")   # train | val | test
    scene_id: str = non_key("")    # e.g. test_00003 (index.json lists them)
    # The file itself; conf/input/dataset_scene.yaml derives it: ${.root}/${.split}/${.scene_id}.mcap
    scene_file: str = non_key("")
    # Not read: what exports record as the model's origin (export.model_path is ${input.model});
    # the yaml sets it to scene_file, which holds the model.
    model: str = non_key("")


@stage(
    "load_dataset_scene", version="1",
    inputs={},
    outputs={"scene": PointCloud, "model": TriangleMesh, "ground_truth": GroundTruth},
    config=DatasetSceneConfig,
    source_files=("scene_file",),
)
def load_dataset_scene(config: DatasetSceneConfig) -> dict:
    """Read ``<root>/<split>/<scene_id>.mcap``: the scan (N points, world frame, metres, per-point
    instance labels), the robot model mesh and the ground truth (J poses, visible fractions)."""
    if not config.scene_file:
        derived = scene_path(config.root, config.split, config.scene_id) if config.root and config.scene_id else None
        raise ValueError(
            "load_dataset_scene: scene_file is empty, and it is what the cache key hashes; set "
            f"input.scene_file={derived or '<root>/<split>/<scene_id>.mcap'} (conf/input/dataset_scene.yaml "
            "derives it from input.root, input.split and input.scene_id)")
    artefacts = read_scene_file(config.scene_file, ("scene", "model", "ground_truth"))
    return {port: artefacts[port] for port in ("scene", "model", "ground_truth")}
