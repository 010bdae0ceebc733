"""Training samples from a generated dataset (plugins/dataset/FORMAT.md), as numpy arrays.

    from plugins.dataset.loader import SceneDataset
    train = SceneDataset(root, "train", voxel_size=0.05)   # the paper downsamples to 5 cm
    sample = train[0]          # Sample: scene_points, labels, model_points, gt_poses, ...
    for sample in train: ...

``SceneDataset`` has ``__len__`` and ``__getitem__``, so it is a map-style
``torch.utils.data.Dataset`` as it stands (this module does not import torch).

Per sample cost: the first read of a scene decodes its MCAP file (~0.2 s per million points);
with ``voxel_size > 0`` the downsampled arrays are then kept in ``<root>/derived/`` as ``.npz``
(milliseconds to read), so every later epoch, and every other process, reads those.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np

from mrg_pipeline.cache import write_atomic
from plugins.lib import meshes
from plugins.lib.voxels import first_in_voxel
from plugins.dataset.synthetic.format import SPLITS, read_index, read_scene_file

# Bump when what the loader derives from a scene file changes (stale derived files are then ignored).
LOADER_VERSION = 1


@dataclass
class Sample:
    """One training sample.

    scene_points:     (N, 3) float32, metres, scene (world) frame.
    labels:           (N,) int32: j >= 0 target instance j (row j of gt_poses), -1 background
                      and outliers, -2 distractor robots.
    model_points:     (M, 3) float32, metres, model frame: area-uniform samples of the model mesh.
    gt_poses:         (J, 4, 4) float64 model-to-scene transforms (x_scene = R x_model + t).
    visible_fraction: (J,) float64 in [0, 1].
    scene_id, tier:   from index.json.
    joints:           (J, A) float64 each instance's joint configuration (rad, m) in posed-arm
                      datasets, columns ``joint_names``; (J, 0) where instances are rigid copies.
    robot:            the scene's target robot (builtin / catalogue name or file stem).
    """

    scene_points: np.ndarray
    labels: np.ndarray
    model_points: np.ndarray
    gt_poses: np.ndarray
    visible_fraction: np.ndarray
    scene_id: str
    tier: str
    joints: np.ndarray | None = None
    joint_names: list[str] | None = None
    robot: str = ""


def voxel_downsample(points: np.ndarray, voxel_size: float, *columns: np.ndarray):
    """One point per occupied voxel of edge ``voxel_size`` (metres), with its other columns.

    The kept point is a real scan point (the first one of its voxel), not the voxel centroid:
    a centroid at an instance's contact with the floor or a neighbour blends surfaces, and its
    label would then name a point that lies on neither. Returns ``(points, *columns)`` in a
    deterministic order (sorted voxel keys); ``voxel_size <= 0`` returns the inputs unchanged.
    """
    if voxel_size <= 0 or len(points) == 0:
        return (points, *columns)
    first = first_in_voxel(points, voxel_size, anchor="origin")
    return (points[first], *(column[first] for column in columns))


def sample_mesh_surface(vertices: np.ndarray, faces: np.ndarray, count: int, seed: int = 0) -> np.ndarray:
    """(count, 3) float64 area-uniform random points on a triangle mesh (plugins.lib.meshes, drawn
    from ``seed``); a mesh without faces (a model given as points) returns its vertices."""
    vertices = np.asarray(vertices, np.float64)
    if len(faces) == 0:
        return vertices.copy()
    return meshes.sample_mesh_surface(vertices, faces, count, np.random.default_rng(seed))


class SceneDataset:
    """Samples of one split of a dataset root, in index.json order.

    root: dataset root (``generate_dataset``'s return value).
    split: train | val | test.
    voxel_size: metres; 0 keeps the full scan and the full model sample.
    model_samples: surface samples of the model before downsampling.
    tiers: keep only these tiers (None: all).
    derived_cache: keep downsampled samples as ``<root>/derived/<settings>/<scene_id>.npz``;
        a read-only root falls back to recomputing.
    seed: seeds the model surface sampling (the same model points for every scene).
    """

    def __init__(self, root: str | os.PathLike, split: str = "train", voxel_size: float = 0.05,
                 model_samples: int = 50_000, tiers: list[str] | None = None, derived_cache: bool = True,
                 seed: int = 0) -> None:
        if split not in SPLITS:
            raise ValueError(f"SceneDataset: split '{split}' is not one of {', '.join(SPLITS)}")
        self.root = Path(root)
        self.index = read_index(self.root)
        self.split = split
        self.voxel_size = float(voxel_size)
        self.model_samples = int(model_samples)
        self.seed = int(seed)
        self.derived_cache = derived_cache
        self.records = [r for r in self.index["scenes"] if r["split"] == split and (tiers is None or r["tier"] in tiers)]
        if not self.records:
            have = {s: len(ids) for s, ids in self.index["splits"].items()}
            raise ValueError(f"SceneDataset: {self.root} has no '{split}' scenes"
                             f"{' of tiers ' + str(tiers) if tiers else ''} (it has {have}); generate them "
                             f"with generate_dataset(..., splits=['{split}'])")
        self._models: dict[str, np.ndarray] = {}  # every scene usually shares one robot: sample once

    def __len__(self) -> int:
        return len(self.records)

    def __iter__(self) -> Iterator[Sample]:
        for i in range(len(self)):
            yield self[i]

    def __getitem__(self, item: int) -> Sample:
        record = self.records[item]
        derived = self._derived_path(record["scene_id"])
        if derived is not None and derived.is_file():
            with contextlib.suppress(OSError, ValueError, KeyError):
                with np.load(derived) as data:
                    return self._sample(record, data["scene_points"], data["labels"], data["model_points"],
                                        data["gt_poses"], data["visible_fraction"])
        artefacts = read_scene_file(self.root / record["file"], ("scene", "model", "ground_truth"))
        scene, model, truth = artefacts["scene"], artefacts["model"], artefacts["ground_truth"]
        points, labels = voxel_downsample(scene.world_points().astype(np.float32), self.voxel_size, scene.labels)
        model_points = self._model_points(model)
        sample = self._sample(record, points, labels, model_points, truth.transforms, truth.visible_fraction)
        if derived is not None:
            self._store(derived, sample)
        return sample

    def _sample(self, record, points, labels, model_points, poses, visible) -> Sample:
        poses = np.asarray(poses, np.float64)
        joints = np.asarray(record.get("joints", np.zeros((len(poses), 0))), np.float64).reshape(len(poses), -1)
        return Sample(np.asarray(points, np.float32), np.asarray(labels, np.int32), np.asarray(model_points, np.float32),
                      poses, np.asarray(visible, np.float64), record["scene_id"], record["tier"], joints,
                      list(record.get("joint_names", [])), record.get("robot", ""))

    def _model_points(self, model) -> np.ndarray:
        digest = hashlib.sha1(model.vertices.tobytes() + model.faces.tobytes()).hexdigest()
        if digest not in self._models:
            surface = sample_mesh_surface(model.vertices.astype(np.float64) + model.origin, model.faces,
                                          self.model_samples, self.seed)
            (points,) = voxel_downsample(surface.astype(np.float32), self.voxel_size)
            self._models[digest] = points
        return self._models[digest]

    def _derived_path(self, scene: str) -> Path | None:
        if not self.derived_cache or self.voxel_size <= 0:
            return None
        settings = f"v{LOADER_VERSION}-voxel{self.voxel_size:g}-model{self.model_samples}-seed{self.seed}"
        return self.root / "derived" / settings / f"{scene}.npz"

    @staticmethod
    def _store(path: Path, sample: Sample) -> None:
        buffer = io.BytesIO()
        np.savez(buffer, scene_points=sample.scene_points, labels=sample.labels, model_points=sample.model_points,
                 gt_poses=sample.gt_poses, visible_fraction=sample.visible_fraction)
        try:
            write_atomic(path, lambda stream: stream.write(buffer.getvalue()))
        except OSError:  # read-only dataset: samples are recomputed, nothing is lost
            pass


def iter_samples(root: str | os.PathLike, split: str = "train", **options) -> Iterator[Sample]:
    """Every sample of a split in order; options as SceneDataset's."""
    yield from SceneDataset(root, split, **options)
