"""Shared fixtures: Hydra ``compose()`` on a temporary cache, so tests never touch ``runs/``."""

from __future__ import annotations

import os

import pytest
from hydra import compose, initialize_config_dir

from mrg_pipeline.config import conf_dir, register_schemas

# Small demo cell for end-to-end tests: same generator as the default demo, fewer points.
SMALL_DEMO = ("input.demo.n_instances=3", "input.demo.seed=7")


@pytest.fixture
def compose_config(tmp_path):
    """compose_config(overrides) -> the resolved config, with the cache under tmp_path."""

    def _compose(overrides=(), cache_dir=None):
        register_schemas()
        with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
            return compose(
                config_name="config",
                overrides=[f"cache.dir={cache_dir or tmp_path / 'cache'}", "progress=false", *overrides],
            )

    return _compose


@pytest.fixture(autouse=True)
def _quiet_threads(monkeypatch):
    # Two cores on CI: keep BLAS from oversubscribing when tests run open3d and numpy together.
    monkeypatch.setenv("OMP_NUM_THREADS", os.environ.get("OMP_NUM_THREADS", "2"))


def pytest_addoption(parser):
    parser.addoption("--benchmarks", action="store_true", default=False,
                     help="also collect tests/benchmarks (pytest-benchmark; not part of the default run)")


def pytest_ignore_collect(collection_path, config):
    if "benchmarks" in collection_path.parts and not config.getoption("--benchmarks"):
        return True
    return None
