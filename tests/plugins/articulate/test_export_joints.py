"""instances.json carries each articulated instance's joints and per-link residuals."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from mrg_pipeline.artefacts import Articulations, PointCloud, Registrations, TriangleMesh
from plugins.export.scene import ExportConfig, export_scene


def _inputs():
    box = trimesh.creation.box(extents=(0.4, 0.3, 0.6))
    model = TriangleMesh(np.asarray(box.vertices), np.asarray(box.faces), name="arm")
    transforms = np.stack([np.eye(4), np.eye(4)])
    transforms[1, :3, 3] = (2.0, 0, 0)
    registrations = Registrations(transforms, [0.9, 0.8], [0.7, 0.6], [0.004, 0.005], [100, 90])
    scene = PointCloud(np.random.default_rng(0).uniform(-1, 3, (500, 3)))
    frames = np.tile(np.eye(4), (2, 2, 1, 1))
    articulations = Articulations(["lift"], ["base", "arm"], [[0.25], [0.0]], frames, [[0.002, np.nan], [0.003, 0.004]],
                                  [[300, 0], [250, 120]], [0.9, 0.0], [True, False],
                                  ["fitted", "rigid: the articulated fit explains 10 scan points, the rigid pose 20"])
    return registrations, scene, model, articulations


def test_instances_json_lists_joints_and_link_residuals():
    registrations, scene, model, articulations = _inputs()
    files = export_scene(ExportConfig(model_path="arm.urdf"), [registrations], scene, [model], articulations)
    instances = json.loads(files["files"].files["instances.json"])["instances"]
    assert list(instances[0])[:2] == ["T", "score"]
    assert instances[0]["joints"] == {"lift": 0.25}
    assert instances[0]["articulated"] is True and instances[0]["articulation"] == "fitted"
    assert instances[0]["links"] == {"base": {"points": 300, "rms": 0.002}, "arm": {"points": 0, "rms": None}}
    assert instances[1]["articulated"] is False and instances[1]["articulation"].startswith("rigid: ")
    assert instances[1]["joints"] == {"lift": 0.0}


def test_without_articulations_instances_json_is_unchanged():
    registrations, scene, model, articulations = _inputs()
    plain = export_scene(ExportConfig(model_path="arm.urdf"), [registrations], scene, [model])
    assert "joints" not in json.loads(plain["files"].files["instances.json"])["instances"][0]
    rigid = Articulations([], [], np.zeros((2, 0)), np.zeros((2, 0, 4, 4)), np.zeros((2, 0)), np.zeros((2, 0)),
                          [0, 0], [False, False], ["rigid: the model has no joints (a mesh file)"] * 2)
    with_rigid = export_scene(ExportConfig(model_path="arm.urdf"), [registrations], scene, [model], rigid)
    assert with_rigid["files"].files["instances.json"] == plain["files"].files["instances.json"]


def test_articulations_of_other_instances_are_refused():
    registrations, scene, model, articulations = _inputs()
    short = Articulations(["lift"], ["base", "arm"], [[0.1]], np.tile(np.eye(4), (1, 2, 1, 1)), [[0.0, 0.0]],
                          [[1, 1]], [1.0], [True], ["fitted"])
    with pytest.raises(ValueError, match="articulations has 1 rows for 2 instances"):
        export_scene(ExportConfig(model_path="arm.urdf"), [registrations], scene, [model], short)
