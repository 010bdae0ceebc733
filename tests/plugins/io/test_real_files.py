"""Real public scans (tests/data/, sources and licences in tests/data/README.md) against the UR10
model: each loads or stops with one line naming the file, as the README's bad-input catalogue says."""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

from plugins.io.inputs import InputConfig, load_inputs
from plugins.io.readers import InputError, read_scene

DATA = Path(__file__).resolve().parents[2] / "data"


@pytest.fixture(scope="module")
def ur10(tmp_path_factory) -> Path:
    from plugins.synth.robots import load_robot

    vertices, faces = load_robot("ur10")
    path = tmp_path_factory.mktemp("model") / "ur10.stl"
    trimesh.Trimesh(vertices, faces, process=False).export(path)
    return path


@pytest.mark.parametrize("name, points", [
    ("fullwave.laz", 10750), ("simple.las", 1065), ("1_4_w_evlr.laz", 1000), ("plane.laz", 28185),
    ("testWithNormals.e57", 2), ("translationWithoutRotation.e57", 4),
])
def test_real_files_read_cleanly(name, points):
    path = DATA / name
    before = hashlib.sha256(path.read_bytes()).hexdigest()
    cloud = read_scene(str(path))
    assert cloud.points.shape == (points, 3) and np.isfinite(cloud.points).all()
    assert hashlib.sha256(path.read_bytes()).hexdigest() == before


@pytest.mark.parametrize("name", ["fullwave.laz", "simple.las", "1_4_w_evlr.laz",
                                  "testWithNormals.e57", "translationWithoutRotation.e57"])
def test_scans_too_sparse_for_a_ur10_are_one_line(name, ur10):
    """Airborne tiles (0.2-63 m between points) and 2- and 4-point files cannot show a 1.44 m robot."""
    path = DATA / name
    with pytest.raises(InputError, match="too coarse for model") as error:
        load_inputs(InputConfig(scene=str(path), model=str(ur10)))
    message = str(error.value)
    assert str(path) in message and str(ur10) in message and "\n" not in message
    assert "1.44 m across" in message


def test_fullwave_tile_names_spacing_size_and_need(ur10):
    path = DATA / "fullwave.laz"
    with pytest.raises(InputError) as error:
        load_inputs(InputConfig(scene=str(path), model=str(ur10)))
    message = str(error.value)
    # its median nearest-neighbour distance is 0.20 m; a 1.44 m model needs 0.09 m or finer
    assert "spacing 0.20 m" in message and "at most 0.090 m" in message
    assert "input.units=mm" not in message


def test_bare_floor_file_loads_and_preprocess_says_it_is_a_floor(ur10):
    from plugins.preprocess.preprocess import PreprocessConfig, preprocess

    loaded = load_inputs(InputConfig(scene=str(DATA / "plane.laz"), model=str(ur10)))
    assert len(loaded["scene"]) == 28185
    with pytest.raises(ValueError, match="bare floor"):
        preprocess(PreprocessConfig(), scene=loaded["scene"], model=loaded["model"])


@pytest.mark.slow
def test_contract_command_on_the_sparse_tile_exits_2_with_one_line(tmp_path, ur10):
    path = DATA / "fullwave.laz"
    out = tmp_path / "out"
    completed = subprocess.run(
        [sys.executable, "-m", "mrg_pipeline", f"input.scene={path}", f"input.model={ur10}", f"hydra.run.dir={out}",
         f"cache.dir={tmp_path / 'cache'}", "progress=false"],
        cwd=tmp_path, env={**os.environ, "HYDRA_FULL_ERROR": "0"}, capture_output=True, text=True, timeout=600)
    assert completed.returncode == 2
    error_lines = [line for line in completed.stderr.splitlines() if line.startswith("error:")]
    assert len(error_lines) == 1 and str(path) in error_lines[0] and "too coarse" in error_lines[0]
    assert "Traceback" not in completed.stderr
    assert not (out / "instances.json").exists()
