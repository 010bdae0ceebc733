"""URDF models: the kinematic model, the rigid mesh at the nominal configuration, mesh URIs, bad files."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from mrg_pipeline.codecs import read_artefacts, write_artefacts
from plugins.io.inputs import InputConfig, load_inputs
from plugins.io.readers import InputError, read_model
from plugins.io.urdf import UrdfConfig, link_transforms, mesh_files, posed_mesh, read_urdf_kinematics

URDF = """<?xml version="1.0"?>
<robot name="toy">
  <link name="base"><visual><geometry><mesh filename="meshes/base.stl"/></geometry></visual></link>
  <link name="arm">
    <visual><origin xyz="0.25 0 0" rpy="0 0 0"/><geometry><mesh filename="package://toy_parts/arm.stl"/></geometry>
    </visual>
  </link>
  <link name="tool"><visual><geometry><box size="0.05 0.05 0.05"/></geometry></visual></link>
  <joint name="lift" type="revolute">
    <parent link="base"/><child link="arm"/><origin xyz="0 0 0.3" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-1.0" upper="1.5" effort="1" velocity="1"/>
  </joint>
  <joint name="slide" type="prismatic">
    <parent link="arm"/><child link="tool"/><origin xyz="0.5 0 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="0" upper="0.2" effort="1" velocity="1"/>
  </joint>
</robot>
"""


@pytest.fixture
def toy_urdf(tmp_path):
    """A URDF with a relative mesh, a package:// mesh (under tmp_path/pkgs) and a primitive."""
    (tmp_path / "robot" / "meshes").mkdir(parents=True)
    trimesh.creation.box(extents=(0.3, 0.3, 0.3), transform=trimesh.transformations.translation_matrix(
        (0, 0, 0.15))).export(tmp_path / "robot" / "meshes" / "base.stl")
    (tmp_path / "pkgs" / "toy_parts").mkdir(parents=True)
    trimesh.creation.box(extents=(0.5, 0.08, 0.08)).export(tmp_path / "pkgs" / "toy_parts" / "arm.stl")
    path = tmp_path / "robot" / "toy.urdf"
    path.write_text(URDF)
    return path, tmp_path / "pkgs"


def test_kinematic_model_of_a_urdf(toy_urdf):
    path, packages = toy_urdf
    model = read_urdf_kinematics(str(path), [str(packages)], {"lift": 0.5}, name="toy")
    assert model.name == "toy"
    assert model.link_names == ["base", "arm", "tool"]
    assert model.joint_names == ["lift", "slide"] and model.joint_types == ["revolute", "prismatic"]
    np.testing.assert_allclose(model.joint_limits, [[-1.0, 1.5], [0.0, 0.2]])
    np.testing.assert_allclose(model.joint_axes, [[0, 1, 0], [1, 0, 0]])
    np.testing.assert_allclose(model.nominal, [0.5, 0.0])
    assert list(model.actuated) == [0, 1]
    # every link with geometry has samples, each on its own link's surface (link frame)
    assert set(np.unique(model.sample_link)) == {0, 1, 2}
    arm = model.samples[model.sample_link == 1]
    assert np.all(np.abs(arm[:, 0] - 0.25) <= 0.25 + 1e-5) and np.all(np.abs(arm[:, 1:]) <= 0.04 + 1e-5)
    np.testing.assert_allclose(np.linalg.norm(model.sample_normals, axis=1), 1.0, atol=1e-5)


def test_rigid_mesh_is_the_tree_at_its_nominal_configuration(toy_urdf):
    path, packages = toy_urdf
    raw = read_model(str(path), UrdfConfig(package_paths=[str(packages)], joints={"lift": 0.5}))
    # the arm box, turned 0.5 rad about y at the joint 0.3 m up: its far end is where the FK says
    model = read_urdf_kinematics(str(path), [str(packages)], {"lift": 0.5})
    frames = link_transforms(model, model.nominal)
    far_end = frames[1] @ np.array([0.5, 0, 0, 1.0])
    np.testing.assert_allclose(far_end[:3], [0.5 * np.cos(0.5), 0, 0.3 - 0.5 * np.sin(0.5)], atol=1e-9)
    vertices, faces = posed_mesh(model, model.nominal)
    assert raw.vertices.shape[1] == 3 and len(raw.faces)
    np.testing.assert_allclose(raw.vertices.min(axis=0), vertices.min(axis=0), atol=1e-6)
    np.testing.assert_allclose(raw.vertices.max(axis=0), vertices.max(axis=0), atol=1e-6)


def test_load_inputs_reads_a_urdf_model(toy_urdf, tmp_path):
    path, packages = toy_urdf
    import open3d as o3d

    points = np.random.default_rng(0).uniform([-1, -1, 0], [1, 1, 1.0], (40000, 3))
    o3d.io.write_point_cloud(str(tmp_path / "scan.ply"), o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points)))
    out = load_inputs(InputConfig(scene=str(tmp_path / "scan.ply"), model=str(path),
                                  urdf=UrdfConfig(package_paths=[str(packages)])))
    assert out["model"].name == "toy" and len(out["model"].faces) > 0


def test_missing_package_mesh_names_the_uri_and_the_setting(toy_urdf):
    path, _ = toy_urdf
    with pytest.raises(InputError, match=r"package://toy_parts/arm.stl.*input.urdf.package_paths"):
        read_urdf_kinematics(str(path))


def test_unknown_nominal_joint_and_out_of_limit_value(toy_urdf):
    path, packages = toy_urdf
    with pytest.raises(InputError, match="input.urdf.joints names \\['elbow'\\]"):
        read_urdf_kinematics(str(path), [str(packages)], {"elbow": 0.1})
    with pytest.raises(InputError, match="outside the limits"):
        read_urdf_kinematics(str(path), [str(packages)], {"lift": 2.0})


def test_not_a_urdf(tmp_path):
    path = tmp_path / "broken.urdf"
    path.write_text("<robot><link name='a'>")
    with pytest.raises(InputError, match="broken.urdf"):
        read_urdf_kinematics(str(path))


def test_mesh_files_lists_the_resolved_meshes(toy_urdf):
    path, packages = toy_urdf
    names = [p.name for p in mesh_files(str(path), [str(packages)])]
    assert names == ["arm.stl", "base.stl"]


def test_kinematic_model_codec_roundtrip(toy_urdf, tmp_path):
    path, packages = toy_urdf
    model = read_urdf_kinematics(str(path), [str(packages)], {"lift": 0.5}, name="toy")
    with open(tmp_path / "entry.mcap", "wb") as stream:
        write_artefacts(stream, {"kinematics": model}, {"name": "load_kinematics"})
    back = read_artefacts(tmp_path / "entry.mcap")["kinematics"]
    assert back.link_names == model.link_names and back.joint_types == model.joint_types
    for name in ("joint_origins", "joint_limits", "nominal", "samples", "sample_link", "faces"):
        np.testing.assert_array_equal(getattr(back, name), getattr(model, name))
