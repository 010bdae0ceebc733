"""A benchmark split read back by the analysis scripts (scripts/*.py): the config of
``+experiment=benchmark`` with the script's overrides, its cache and its scenes."""

from __future__ import annotations

from dataclasses import dataclass

from omegaconf import DictConfig

from mrg_pipeline.cache import Cache

from .benchmark import BenchmarkConfig, BenchmarkScene, benchmark_config, synthetic_scenes


@dataclass
class Split:
    cfg: DictConfig                 # the composed config (``+experiment=benchmark progress=false`` + overrides)
    bench: BenchmarkConfig
    cache: Cache
    scenes: list[BenchmarkScene]    # the split's scenes, ``benchmark.max_scenes`` applied
    info: dict                      # synthetic_scenes' info (the dataset root, ...)


def open_split(overrides: list[str]) -> Split:
    """The benchmark split that ``python -m mrg_pipeline +experiment=benchmark <overrides>`` runs
    (generated if not cached yet)."""
    from hydra import compose, initialize_config_dir

    from mrg_pipeline.cli import resolve_cache_dir
    from mrg_pipeline.config import conf_dir, register_schemas

    register_schemas()
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        cfg = compose("config", overrides=["+experiment=benchmark", "progress=false", *overrides])
    bench = benchmark_config(cfg.benchmark)
    cache = Cache(resolve_cache_dir(cfg.cache.dir))
    scenes, info = synthetic_scenes(bench, cache.directory, progress=False)
    if bench.max_scenes > 0:
        scenes = scenes[: bench.max_scenes]
    return Split(cfg, bench, cache, scenes, info)
