"""A generated dataset scene is articulated: its robot's URDF read at the generator's home pose."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from mrg_pipeline.artefacts import TriangleMesh
from mrg_pipeline.codecs import write_artefacts
from plugins.articulate.articulate import KinematicsConfig, load_kinematics
from plugins.articulate.articulate import _content_key
from plugins.io.urdf import posed_mesh
from plugins.synth.robots import BUILTIN_ROBOTS, builtin_spec, load_robot, resolve_urdf


def _scene_file(path, robot: str):
    vertices, faces = load_robot(robot)
    with open(path, "wb") as stream:
        write_artefacts(stream, {"model": TriangleMesh(vertices, faces, name=robot)},
                        {"stage": "dataset_scene", "version": 1, "key": "k", "config": {"robot": robot},
                         "record": {"robot": robot, "scene_id": path.stem}})
    return vertices


# kuka_kr210: a catalogue arm whose visual meshes are in inches, drawn from its collision meshes
@pytest.mark.parametrize("robot", ["ur10", "kuka_kr210"])
def test_a_dataset_scene_gives_its_robots_kinematics_at_home(tmp_path, robot):
    try:
        installed = resolve_urdf(builtin_spec(robot)).is_file()
    except ValueError:
        installed = False
    if not installed:
        pytest.skip(f"{robot} URDF not installed")
    path = tmp_path / "test_00000.mcap"
    model_vertices = _scene_file(path, robot)
    kinematics = load_kinematics(KinematicsConfig(path=str(path), samples=1000))["kinematics"]
    assert kinematics.articulated and kinematics.name == robot
    home = dict(builtin_spec(robot).joints)
    for j in kinematics.actuated:
        assert kinematics.nominal[j] == pytest.approx(home.get(kinematics.joint_names[j], 0.0))
    # the kinematic tree at its nominal configuration is the scene's model mesh
    vertices, _ = posed_mesh(kinematics, kinematics.nominal)
    distance, _ = cKDTree(vertices).query(model_vertices[::20])
    assert distance.max() < 1e-6


def test_the_key_of_a_dataset_scene_names_its_robot(tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    _scene_file(tmp_path / "a" / "test_00000.mcap", "ur10")
    _scene_file(tmp_path / "b" / "test_00000.mcap", "ur5")
    keys = [_content_key(KinematicsConfig(path=str(tmp_path / d / "test_00000.mcap"))) for d in "ab"]
    assert keys[0]["robot"] == "ur10" and keys[1]["robot"] == "ur5" and keys[0] != keys[1]


def test_the_demo_without_a_model_file_gives_its_robots_kinematics(compose_config):
    if not resolve_urdf(BUILTIN_ROBOTS["ur10"]).is_file():
        pytest.skip("ur10 URDF not installed")
    cfg = compose_config(["input.demo.robot=ur10"])
    assert cfg.kinematics.robot == "ur10" and cfg.kinematics.path is None
    kinematics = load_kinematics(KinematicsConfig(robot="ur10", samples=500))["kinematics"]
    assert kinematics.articulated and kinematics.name == "ur10"
    # a model file wins over the demo's robot
    assert not load_kinematics(KinematicsConfig(path="arm.stl", robot="ur10"))["kinematics"].articulated
