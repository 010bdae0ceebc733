"""Articulated robots in the exports: scene.glb, scene.xml and scene.mcap place every link at the fit.

The articulations are made by forward kinematics at known joint values (what the articulate stage
writes for a fitted instance), so each file's link frames can be checked against them.
"""

from __future__ import annotations

import io

import mujoco
import numpy as np
import pytest
import trimesh

from mrg_pipeline.artefacts import Articulations, PointCloud, Registrations, TriangleMesh
from mrg_pipeline.geometry import make_transform, yaw_rotation
from plugins.export.scene import ExportConfig, export_scene
from plugins.export.sim import ExportSimConfig, export_sim
from plugins.io.urdf import link_transforms, posed_mesh, read_urdf_kinematics
from plugins.synth.robots import BUILTIN_ROBOTS, resolve_urdf

from .scans import UR10_HOME

POSES = np.stack([make_transform(yaw_rotation(0.4), [1.0, 1.0, 0.0]),
                  make_transform(yaw_rotation(2.5), [4.0, 2.5, 0.05])])


@pytest.fixture(scope="module")
def ur10():
    try:
        path = resolve_urdf(BUILTIN_ROBOTS["ur10"])
    except ValueError as error:
        pytest.skip(str(error))
    return read_urdf_kinematics(str(path), joints=UR10_HOME, name="ur10", samples=2000)


def _fit(kinematics, poses=POSES, seed=0, fitted=(True, False)):
    """Registrations, articulations (instance 0 at random joints, 1 at the nominal ones) and the
    rigid model (the URDF at its nominal configuration)."""
    rng = np.random.default_rng(seed)
    actuated = kinematics.actuated
    joints = np.tile(kinematics.nominal[actuated], (len(poses), 1))
    joints[0] += rng.uniform(-0.4, 0.4, len(actuated))
    frames = []
    for pose, q in zip(poses, joints):
        full = kinematics.nominal.copy()
        full[actuated] = q
        frames.append(pose @ link_transforms(kinematics, full))
    count, links = len(poses), len(kinematics.link_names)
    articulations = Articulations([kinematics.joint_names[j] for j in actuated], list(kinematics.link_names), joints,
                                  np.stack(frames), np.full((count, links), 0.002), np.full((count, links), 300),
                                  np.full(count, 0.9), list(fitted), ["fitted" if f else "rigid: why" for f in fitted])
    registrations = Registrations(poses, np.full(count, 0.9), np.full(count, 0.7), np.full(count, 0.004),
                                  np.full(count, 100))
    vertices, faces = posed_mesh(kinematics, kinematics.nominal)
    model = TriangleMesh(vertices, faces, name=kinematics.name)
    scene = PointCloud(np.random.default_rng(1).uniform([0, 0, 0], [6, 4, 0.01], (2000, 3)))
    return registrations, articulations, model, scene


def _local(frame_of_parent, frame):
    return np.linalg.inv(frame_of_parent) @ frame


def test_glb_has_a_node_per_link_at_the_fitted_frame(ur10):
    registrations, articulations, model, scene = _fit(ur10)
    files = export_scene(ExportConfig(model_path="ur10.urdf"), [registrations], scene, [model], articulations, ur10)
    glb = trimesh.load(io.BytesIO(files["files"].files["scene.glb"]), file_type="glb")
    for index, name in enumerate(["ur10_01", "ur10_02"]):
        matrix, geometry = glb.graph.get(name)
        np.testing.assert_allclose(matrix, registrations.transforms[index], atol=1e-6)
        assert geometry is None  # the links carry the meshes
        for k, link in enumerate(ur10.link_names):
            matrix, geometry = glb.graph.get(f"{name}/{link}")
            np.testing.assert_allclose(matrix, articulations.link_transforms[index, k], atol=1e-5)
    # every link's mesh is stored once, shared by both instances, and the posed meshes are the fit's
    shoulder = ur10.link_names.index("shoulder_link")
    _, geometry = glb.graph.get("ur10_01/shoulder_link")
    assert geometry == "ur10/shoulder_link" and glb.graph.get("ur10_02/shoulder_link")[1] == geometry
    own = ur10.vertex_link == shoulder
    np.testing.assert_allclose(np.sort(glb.geometry[geometry].vertices, axis=0),
                               np.sort(ur10.vertices[own].astype(np.float64), axis=0), atol=1e-6)
    # the raised arm is not the rigid model: its wrist sits elsewhere than the nominal one's would
    wrist = ur10.link_names.index("wrist_3_link")
    nominal = registrations.transforms[0] @ link_transforms(ur10, ur10.nominal)[wrist]
    assert np.linalg.norm(glb.graph.get("ur10_01/wrist_3_link")[0][:3, 3] - nominal[:3, 3]) > 0.05


def test_glb_of_a_mesh_model_is_unchanged_by_rigid_articulations(ur10):
    registrations, articulations, model, scene = _fit(ur10)
    plain = export_scene(ExportConfig(), [registrations], scene, [model])
    glb = trimesh.load(io.BytesIO(plain["files"].files["scene.glb"]), file_type="glb")
    assert glb.graph.get("ur10_01")[1] is not None and "ur10_01/base_link" not in glb.graph.nodes
