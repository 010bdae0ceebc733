"""The scan checked against the model at load: non-finite rows dropped once (with a warning), a
millimetre scan read as metres and a scan too sparse for the model refused in one line, and the
legitimate cells (a 6 m cell, a 50 m hall, 2 cm and 5 cm spacing) let through."""

from __future__ import annotations

import hashlib
import logging

import numpy as np
import open3d as o3d
import pytest
import trimesh

from plugins.io.inputs import InputConfig, load_inputs
from plugins.io.checks import MIN_MODEL_SPANS, point_spacing
from plugins.io.readers import InputError

# A UR10's bounding box (0.71 x 0.47 x 1.17 m, 1.44 m diagonal) as a box: the checks see only its size.
UR10_BOX = (0.71, 0.47, 1.17)


def _digest(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _write_model(tmp_path, extents=UR10_BOX):
    path = tmp_path / "robot.stl"
    trimesh.creation.box(extents=extents).export(path)
    return path


def _write_ply(path, points, colors=None):
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    if colors is not None:
        cloud.colors = o3d.utility.Vector3dVector(colors / 255.0)
    o3d.io.write_point_cloud(str(path), cloud)
    return path


def _grid(width, depth, spacing, rng):
    """(N, 3) float64: a floor of width x depth metres on a jittered grid of ``spacing``."""
    x, y = np.meshgrid(np.arange(0, width, spacing), np.arange(0, depth, spacing), indexing="ij")
    xy = np.column_stack([x.ravel(), y.ravel()]) + rng.uniform(-0.1, 0.1, (x.size, 2)) * spacing
    return np.column_stack([xy, rng.normal(0, 0.002, len(xy))])


def _cell(spacing, width=6.0, depth=6.0, seed=0):
    """A scan-like cell: a floor and a UR10-sized box standing on it, both sampled at ``spacing``."""
    rng = np.random.default_rng(seed)
    box = trimesh.creation.box(extents=UR10_BOX)
    count = int(box.area / spacing**2)
    robot, _ = trimesh.sample.sample_surface(box, max(count, 8), seed=seed)
    robot = np.asarray(robot) + [width / 2, depth / 2, UR10_BOX[2] / 2]
    return np.vstack([_grid(width, depth, spacing, rng), robot])


# ---- 1: non-finite rows ------------------------------------------------------------------------

def _with_non_finite_rows(points):
    points = points.copy()
    points[5] = [np.nan, 1.0, 1.0]
    points[17] = [1.0, np.inf, -np.inf]
    return points


@pytest.mark.parametrize("suffix", [".ply", ".xyz"])
def test_non_finite_rows_are_dropped_once_at_load_with_a_warning(tmp_path, suffix, caplog):
    points = _with_non_finite_rows(_cell(0.05))
    colors = np.random.default_rng(1).integers(0, 256, size=(len(points), 3))
    path = tmp_path / f"scan{suffix}"
    if suffix == ".ply":
        _write_ply(path, points, colors)
    else:
        np.savetxt(path, np.hstack([points, colors]), fmt=["%.6f"] * 3 + ["%d"] * 3)
    before = _digest(path)
    with caplog.at_level(logging.WARNING, logger="plugins.io"):
        scene = load_inputs(InputConfig(scene=str(path), model=str(_write_model(tmp_path))))["scene"]
    assert _digest(path) == before  # the user's file stays as it was
    keep = np.ones(len(points), bool)
    keep[[5, 17]] = False
    assert len(scene) == keep.sum() and np.isfinite(scene.points).all()
    np.testing.assert_allclose(scene.world_points(), points[keep], atol=1e-5)
    np.testing.assert_array_equal(scene.colors, colors[keep])  # colours stay with their points
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1, warnings
    assert "dropped 2 of" in warnings[0] and "NaN or Inf" in warnings[0] and str(path) in warnings[0]


def test_finite_scan_loads_without_a_warning(tmp_path, caplog):
    path = _write_ply(tmp_path / "scan.ply", _cell(0.05))
    with caplog.at_level(logging.WARNING, logger="plugins.io"):
        load_inputs(InputConfig(scene=str(path), model=str(_write_model(tmp_path))))
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING]


def test_all_non_finite_scan_is_an_error(tmp_path):
    path = _write_ply(tmp_path / "nan.ply", np.full((50, 3), np.nan))
    with pytest.raises(InputError, match="no finite coordinates") as error:
        load_inputs(InputConfig(scene=str(path), model=str(_write_model(tmp_path))))
    assert str(path) in str(error.value)


@pytest.mark.slow
def test_scan_with_non_finite_rows_runs_the_contract_command(tmp_path, toy_mesh, toy_scene):
    """End to end: before, one NaN row ran every stage and then failed in export_sim's JSON."""
    import json
    import os
    import subprocess
    import sys

    scene_path = _write_ply(tmp_path / "cell scan.ply", _with_non_finite_rows(toy_scene.world_points()))
    model_path = tmp_path / "toy_arm.stl"
    trimesh.Trimesh(toy_mesh.vertices, toy_mesh.faces, process=False).export(model_path)
    out = tmp_path / "out"
    completed = subprocess.run(
        [sys.executable, "-m", "mrg_pipeline", f"input.scene={scene_path}", f"input.model={model_path}",
         f"hydra.run.dir={out}", f"cache.dir={tmp_path / 'cache'}", "progress=false"],
        cwd=tmp_path, env={**os.environ, "HYDRA_FULL_ERROR": "0"}, capture_output=True, text=True, timeout=600)
    assert completed.returncode == 0, completed.stderr[-3000:]
    document = json.loads((out / "instances.json").read_text())
    assert isinstance(document["instances"], list)
    assert "dropped 2 of" in (out / "cli.log").read_text() + completed.stderr


# ---- 2: a millimetre scan read as metres ---------------------------------------------------------

def test_millimetre_scan_with_metre_model_names_the_file_and_the_fix(tmp_path):
    """A 6 m cell at 1 cm spacing, in millimetres: read as metres it is 6 km at 10 m spacing."""
    points_mm = _cell(0.01) * 1000.0
    path = _write_ply(tmp_path / "cell_mm.ply", points_mm)
    model = str(_write_model(tmp_path))
    with pytest.raises(InputError, match=r"input\.units=mm") as error:
        load_inputs(InputConfig(scene=str(path), model=model))
    message = str(error.value)
    assert str(path) in message and "\n" not in message
    assert "input.model_units=m" in message  # input.units alone would read the metre model as mm too
    scene = load_inputs(InputConfig(scene=str(path), model=model, units="mm", model_units="m"))["scene"]
    assert np.ptp(scene.points, axis=0).max() == pytest.approx(6.0, abs=0.1)


@pytest.mark.parametrize("width, depth, spacing", [
    (6.0, 6.0, 0.01),      # a robot cell
    (50.0, 40.0, 0.05),    # a hall, coarsely scanned
])
def test_legitimate_cells_pass(tmp_path, width, depth, spacing):
    path = _write_ply(tmp_path / "cell.ply", _cell(spacing, width, depth))
    scene = load_inputs(InputConfig(scene=str(path), model=str(_write_model(tmp_path))))["scene"]
    assert len(scene) > 0


# ---- 10: a scan too sparse for the model ---------------------------------------------------------

@pytest.mark.parametrize("spacing", [0.003, 0.02, 0.05])
def test_supported_spacings_pass_for_a_ur10(tmp_path, spacing):
    width = 2.5 if spacing < 0.01 else 6.0  # a 3 mm floor of 6 m would be 4 M points
    path = _write_ply(tmp_path / "cell.ply", _cell(spacing, width, width))
    load_inputs(InputConfig(scene=str(path), model=str(_write_model(tmp_path))))


def test_scan_too_sparse_for_the_model_is_one_line(tmp_path):
    """A 50 x 40 m tile at 0.5 m spacing (airborne-like) against a UR10: spacing, size, need."""
    points = _grid(50.0, 40.0, 0.5, np.random.default_rng(0))
    path = _write_ply(tmp_path / "tile.ply", points)
    model = _write_model(tmp_path)
    with pytest.raises(InputError, match="too coarse") as error:
        load_inputs(InputConfig(scene=str(path), model=str(model)))
    message = str(error.value)
    assert str(path) in message and str(model) in message and "\n" not in message
    size = float(np.linalg.norm(UR10_BOX))
    assert f"spacing {point_spacing(points):.2f} m" in message and f"{size:.2f} m across" in message  # the spacing and the model's size
    assert f"at most {size / MIN_MODEL_SPANS:.3f} m" in message  # the spacing the model needs
    assert "input.units=mm" not in message  # a real metre tile is no unit mistake


def test_point_spacing_ignores_duplicates_and_is_deterministic():
    rng = np.random.default_rng(3)
    grid = _grid(5.0, 5.0, 0.04, rng)
    doubled = np.vstack([grid, grid])  # multiple returns or merged stations repeat points exactly
    assert point_spacing(grid) == pytest.approx(0.04, rel=0.15)
    assert point_spacing(doubled) == pytest.approx(point_spacing(grid), rel=0.05)
    assert point_spacing(doubled) == point_spacing(doubled)
