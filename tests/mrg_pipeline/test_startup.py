"""Process start: ``--help`` and the stage listing load the registry without the heavy libraries.

Stages import torch, open3d, matplotlib, trimesh and mujoco inside the functions that use them, so
that a user who asks for help or lists the stages does not wait seconds for imports; each check
runs in a fresh interpreter, since this test process has long imported them all.
"""

from __future__ import annotations

import copy
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
HEAVY = ("torch", "open3d", "matplotlib", "trimesh", "mujoco")

_PROBE = """
import io, json, sys
from contextlib import redirect_stdout
heavy = {heavy!r}
with redirect_stdout(io.StringIO()):
    try:
        {call}
    except SystemExit:
        pass
print(json.dumps(sorted(m for m in heavy if m in sys.modules)))
"""

CALLS = {
    "--help": "sys.argv = ['mrg_pipeline', '--help']; from mrg_pipeline.cli import main; main()",
    "stages": "from mrg_pipeline.stages import main; main([])",
    "registry": "from mrg_pipeline.config import register_schemas; register_schemas()",
}


def _imported(call: str, heavy: tuple[str, ...]) -> list[str]:
    done = subprocess.run([sys.executable, "-c", _PROBE.format(heavy=heavy, call=call)], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("what", ["--help", "stages"])
def test_help_and_stage_listing_import_no_heavy_library(what):
    assert _imported(CALLS[what], HEAVY) == []


@pytest.mark.xfail(strict=True, reason="scipy.spatial (which imports scipy.sparse) is a top-level import of "
                   "plugins/lib/clouds.py, plugins/filter/filter_optimize.py, plugins/preprocess, "
                   "plugins/features and plugins/estimators; remove the mark once they import it lazily")
def test_registry_load_imports_no_scipy_sparse():
    assert _imported(CALLS["registry"], ("scipy.sparse",)) == []


def test_lazy_imports_stay_in_the_code_hash():
    """A module a stage imports only inside a function (foxglove_scene, mjcf in export_sim) is still
    part of its cache key: editing it invalidates the stage's cached files."""
    from mrg_pipeline.registry import load_plugins

    registry = load_plugins()
    sim_files = {p.name for p in registry.get("export_sim").code_files}
    assert {"sim.py", "foxglove_scene.py", "mjcf.py", "scene.py", "common.py"} <= sim_files
    assert "render.py" in {p.name for p in registry.get("report").code_files}


def test_config_repositories_share_the_config_store():
    """Hydra deep-copies the ConfigStore with every config repository (over a hundred times for
    ``--help``); after share_config_store the copy is the store itself."""
    from hydra.core.config_store import ConfigStore

    from mrg_pipeline.cli import share_config_store

    share_config_store()
    share_config_store()  # idempotent
    store = ConfigStore.instance()
    assert copy.deepcopy(store) is store
    assert copy.deepcopy({"store": store})["store"] is store


_COMPOSE = """
import sys
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf
from mrg_pipeline.config import conf_dir, register_schemas
if {shared!r}:
    from mrg_pipeline.cli import share_config_store
    share_config_store()
register_schemas()
with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
    for overrides in {overrides!r}:
        print(OmegaConf.to_yaml(compose("config", overrides=overrides)))
"""


def test_sharing_the_config_store_composes_the_same_configs():
    """The CLI lets Hydra's config repositories share the ConfigStore instead of deep-copying it
    (most of ``--help``'s time); every composed config must stay what Hydra's own copies give."""
    overrides = [[], ["+experiment=ablation_ihg"], ["+experiment=benchmark", "filter.theta=0.6"]]

    def composed(shared: bool) -> str:
        done = subprocess.run([sys.executable, "-c", _COMPOSE.format(shared=shared, overrides=overrides)],
                              cwd=ROOT, capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, done.stderr[-2000:]
        return done.stdout

    shared, copied = composed(True), composed(False)
    assert "ablation" in shared or "ihg" in shared
    assert shared == copied


def test_shared_config_store_is_not_copied():
    from hydra.core.config_store import ConfigStore

    from mrg_pipeline.cli import share_config_store

    share_config_store()
    store = ConfigStore.instance()
    assert copy.deepcopy(store) is store
