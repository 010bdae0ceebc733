"""Training data of the learned comparison estimators (``consac``, ``pointclm``): labelled correspondences.

A training problem is one synthetic scene's putative correspondences, as the benchmark's
pipeline computes them (``+experiment=compare_methods``: input -> preprocess -> FPFH matching,
through the engine's cache), with each correspondence labelled by the ground-truth instance it
is an inlier of (residual <= inlier_factor x resolution under that instance's pose; -1: outlier).

Only the ``train`` and ``val`` splits of a dataset are ever read here (training chooses nothing on
a test split). The dataset is the benchmark's (``benchmark.dataset``: UR10 cells); the train split
is generated with only train scenes (``train_fraction=1``), which leaves scene seeds and the root
unchanged (seeds hash split and index, the fractions are not in the key).

    problems = load_problems("train", 30)      # list[TrainingProblem], cached in <cache>/baselines_data/
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

SPLITS = ("train", "val")


# Folders saved before the fields took the model/scene names keep loading.
LEGACY_NAMES = {"model_corr": "src", "scene_corr": "tgt"}


@dataclass
class TrainingProblem:
    """One scene's correspondences in local frames with instance labels.

    model_corr, scene_corr: (C, 3) float32 model / scene position of each correspondence.
    score:    (C,) float32 matching score.
    labels:   (C,) int64 ground-truth instance the correspondence is an inlier of, -1 for outliers.
    model_points: (N, 3) float32 the coarse model cloud (for overlap and duplicate checks).
    resolution, diameter: metres (the scene's point spacing and the model's diameter).
    gt_local: (G, 4, 4) float64 ground-truth poses in the clouds' local frames.
    """

    scene_id: str
    model_corr: np.ndarray
    scene_corr: np.ndarray
    score: np.ndarray
    labels: np.ndarray
    model_points: np.ndarray
    resolution: float
    diameter: float
    gt_local: np.ndarray

    def save(self, path: Path) -> None:
        tmp = path.with_suffix(".tmp.npz")
        np.savez(tmp, **{f.name: getattr(self, f.name) for f in dataclasses.fields(self)})
        tmp.replace(path)

    @classmethod
    def load(cls, path: Path) -> "TrainingProblem":
        with np.load(path) as data:
            values = {f.name: data[f.name if f.name in data else LEGACY_NAMES.get(f.name, f.name)]
                      for f in dataclasses.fields(cls)}
        values["scene_id"] = str(values["scene_id"])
        values["resolution"], values["diameter"] = float(values["resolution"]), float(values["diameter"])
        return cls(**values)


def label_correspondences(model_corr: np.ndarray, scene_corr: np.ndarray, gt_local: np.ndarray,
                          threshold: float) -> np.ndarray:
    """(C,) int64 index of the instance whose pose maps model_corr within ``threshold`` of scene_corr
    (nearest), -1: none."""
    if len(gt_local) == 0 or len(model_corr) == 0:
        return np.full(len(model_corr), -1, np.int64)
    moved = np.einsum("gij,cj->gci", gt_local[:, :3, :3], model_corr) + gt_local[:, None, :3, 3]
    residual = np.linalg.norm(moved - scene_corr[None], axis=2)  # (G, C)
    best = residual.argmin(axis=0)
    return np.where(residual[best, np.arange(len(model_corr))] <= threshold, best, -1).astype(np.int64)


def compose_benchmark(overrides: list[str] = ()):
    """The composed ``+experiment=compare_methods`` config (its pipeline nodes and benchmark.dataset)."""
    from hydra import compose, initialize_config_dir

    from mrg_pipeline.config import conf_dir, register_schemas

    register_schemas()
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        return compose(config_name="config", overrides=["+experiment=compare_methods", "progress=false", *overrides])


def _scenes(cfg, split: str, n_scenes: int, cache_dir: Path) -> list[dict]:
    from omegaconf import OmegaConf

    from plugins.dataset.synthetic.format import read_index, scene_path
    from plugins.dataset.synthetic.generate import as_dataset_config, generate_dataset, split_sizes

    dataset = as_dataset_config(OmegaConf.to_container(cfg.benchmark.dataset, resolve=True))
    available = split_sizes(dataset)[split]
    if n_scenes > available:
        raise ValueError(f"train_data: the {split} split has {available} scenes, asked for {n_scenes}; "
                         "lower n_scenes")
    # Only the first n_scenes of the split: fractions that make the split exactly that long.
    only = dataclasses.replace(dataset, n_scenes=n_scenes, train_fraction=float(split == "train"),
                               val_fraction=float(split == "val"), test_fraction=0.0, splits=[split],
                               progress=False, workers=1)
    root = generate_dataset(only, cache_dir=cache_dir)
    records = [r for r in read_index(root)["scenes"] if r["split"] == split][:n_scenes]
    records = sorted(records, key=lambda r: r["scene_id"])
    return [{"root": str(root), "split": split, "scene_id": r["scene_id"],
             "scene_file": str(scene_path(root, split, r["scene_id"]))} for r in records]


def _problem_of(cfg, fields: dict, cache, inlier_factor: float) -> TrainingProblem:
    import copy

    from omegaconf import OmegaConf

    from mrg_pipeline.dag import build_pipeline
    from mrg_pipeline.geometry import model_diameter, world_to_local
    from mrg_pipeline.runner import run_pipeline
    from plugins.lib import clouds as ops

    scene_cfg = copy.deepcopy(cfg)
    for name, value in fields.items():
        OmegaConf.update(scene_cfg, f"input.{name}", value, merge=False)
    entries = {name: OmegaConf.to_container(scene_cfg[name], resolve=True)
               for name in ("input", "preprocess", "correspondences")}
    outputs = run_pipeline(build_pipeline(entries), cache, requested=["input", "preprocess", "correspondences"],
                           progress=False).outputs
    model, scene = outputs["preprocess"]["model_coarse"], outputs["preprocess"]["scene_coarse"]
    matches = outputs["correspondences"]["correspondences"]
    truth = outputs["input"]["ground_truth"]
    model_points = model.points.astype(np.float64)
    model_corr = model_points[matches.model_rows]
    scene_corr = scene.points.astype(np.float64)[matches.scene_rows]
    resolution = float(ops.point_resolution(scene.points))
    gt_local = world_to_local(truth.transforms, model.origin, scene.origin).reshape(-1, 4, 4)
    labels = label_correspondences(model_corr, scene_corr, gt_local, inlier_factor * resolution)
    return TrainingProblem(fields["scene_id"], model_corr.astype(np.float32), scene_corr.astype(np.float32),
                           matches.score.astype(np.float32), labels, model.points.astype(np.float32),
                           resolution, float(model_diameter(model_points)), gt_local)


def load_problems(split: str, n_scenes: int, inlier_factor: float = 2.0, overrides: list[str] = (),
                  cache_dir: str | Path | None = None, part: tuple[int, int] = (0, 1),
                  computed_only: bool = False) -> list[TrainingProblem]:
    """The first ``n_scenes`` labelled problems of ``split`` (train or val), computed once and cached.

    The cache file's name hashes the composed pipeline upstream of the estimator and the labelling,
    so a changed matcher or dataset makes new files. part = (offset, stride): only the scenes
    offset, offset + stride, ... (several processes computing one split's problems side by side);
    computed_only: skip the scenes whose problem is not computed yet (nothing is run).
    """
    if split not in SPLITS:
        raise ValueError(f"train_data: split must be one of {SPLITS} (never a test split), got '{split}'")
    from omegaconf import OmegaConf

    from mrg_pipeline.cache import Cache

    cfg = compose_benchmark(list(overrides))
    cache_root = Path(cache_dir or cfg.cache.dir)
    cache = Cache(cache_root)
    upstream = {name: OmegaConf.to_container(cfg[name], resolve=True) for name in ("preprocess", "correspondences")}
    upstream["dataset"] = OmegaConf.to_container(cfg.benchmark.dataset, resolve=True)
    upstream["inlier_factor"] = inlier_factor
    tag = hashlib.sha256(json.dumps(upstream, sort_keys=True, default=str).encode()).hexdigest()[:16]
    folder = cache_root / "baselines_data" / tag
    folder.mkdir(parents=True, exist_ok=True)
    problems = []
    for fields in _scenes(cfg, split, n_scenes, cache_root)[part[0]::part[1]]:
        path = folder / f"{split}_{fields['scene_id']}.npz"
        if path.is_file():
            problems.append(TrainingProblem.load(path))
            continue
        if computed_only:
            continue
        problem = _problem_of(cfg, fields, cache, inlier_factor)
        problem.save(path)
        log.info("%s: %d correspondences, %d inliers of %d instances", fields["scene_id"], len(problem.labels),
                 int((problem.labels >= 0).sum()), len(problem.gt_local))
        problems.append(problem)
    return problems


def problems_in(folder: str | Path, split: str) -> list[TrainingProblem]:
    """Every problem of ``split`` that ``load_problems`` saved in ``folder`` (no config composed, nothing run)."""
    if split not in SPLITS:
        raise ValueError(f"train_data: split must be one of {SPLITS} (never a test split), got '{split}'")
    paths = sorted(Path(folder).glob(f"{split}_*.npz"))
    if not paths:
        raise ValueError(f"train_data: no {split} problems in '{folder}'; compute them with "
                         f"`python -m plugins.estimators.train_data {split} <n_scenes>`")
    return [TrainingProblem.load(path) for path in paths]


def split_problems(split: str, n_scenes: int, data_dir: str = "") -> list[TrainingProblem]:
    """The training problems of a trainer's ``split``: from ``data_dir`` when given (every train
    problem there, the first ``n_scenes`` val problems), else computed by ``load_problems``."""
    if not data_dir:
        return load_problems(split, n_scenes)
    problems = problems_in(data_dir, split)
    return problems if split == "train" else problems[:n_scenes]


def add_trainer_arguments(parser, default_out: str) -> None:
    """The command-line options every baseline trainer shares (data, threads, seed, output)."""
    parser.add_argument("--train-scenes", type=int, default=24)
    parser.add_argument("--val-scenes", type=int, default=10)
    parser.add_argument("--max-correspondences", type=int, default=4000)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--data-dir", default="",
                        help="a folder of problems load_problems saved (<cache>/baselines_data/<tag>): train on "
                             "every train_*.npz there, validate on the first --val-scenes val_*.npz")
    parser.add_argument("--out", default=default_out)


if __name__ == "__main__":  # python -m plugins.estimators.train_data train 30 [offset stride]
    import sys

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    part = (int(sys.argv[3]), int(sys.argv[4])) if len(sys.argv) > 4 else (0, 1)
    for item in load_problems(sys.argv[1], int(sys.argv[2]), part=part):
        print(item.scene_id, len(item.labels), int((item.labels >= 0).sum()), len(item.gt_local),
              np.bincount(item.labels[item.labels >= 0], minlength=len(item.gt_local)).tolist())
