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
from plugins.io.urdf import link_transforms, posed_mesh

from .scans import ur10_model

POSES = np.stack([make_transform(yaw_rotation(0.4), [1.0, 1.0, 0.0]),
                  make_transform(yaw_rotation(2.5), [4.0, 2.5, 0.05])])


@pytest.fixture(scope="module")
def ur10():
    return ur10_model(2000)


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


def _sim_files(kinematics, seed=0, **config):
    registrations, articulations, model, scene = _fit(kinematics, seed=seed)
    files = export_sim(ExportSimConfig(**config), [registrations], scene, [model], articulations=articulations,
                       kinematics=kinematics)["files"].files
    return files, registrations, articulations


def _compiled(files):
    spec = mujoco.MjSpec.from_string(files["scene.xml"].decode())
    spec.assets = {name: data for name, data in files.items() if name.endswith(".stl")}
    return spec.compile()


def test_mjcf_is_the_kinematic_tree_at_the_fitted_joints_and_mujoco_fk_places_the_links(ur10):
    files, registrations, articulations = _sim_files(ur10)
    model = _compiled(files)
    data = mujoco.MjData(model)  # qpos = qpos0: the joints' refs, the fitted values
    mujoco.mj_kinematics(model, data)
    actuated = [ur10.joint_names[j] for j in ur10.actuated]
    for index, name in enumerate(["ur10_01", "ur10_02"]):
        for joint, value in zip(actuated, articulations.joints[index]):
            address = model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"{name}/{joint}")]
            assert data.qpos[address] == pytest.approx(value, abs=1e-12)
        for k, link in enumerate(ur10.link_names):
            body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name if k == 0 else f"{name}/{link}")
            assert body >= 0, link
            np.testing.assert_allclose(data.xpos[body], articulations.link_transforms[index, k, :3, 3], atol=1e-9)
            np.testing.assert_allclose(data.xmat[body].reshape(3, 3), articulations.link_transforms[index, k, :3, :3],
                                       atol=1e-9)
    # the keyframe holds the same configuration; the joints are the URDF's hinges with its limits
    key = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_KEY, "fitted")
    np.testing.assert_array_equal(model.key_qpos[key], model.qpos0)
    assert model.nq == 2 * len(actuated) and set(model.jnt_type.tolist()) == {int(mujoco.mjtJoint.mjJNT_HINGE)}
    elbow = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, "ur10_01/elbow_joint")
    np.testing.assert_allclose(model.jnt_range[elbow], ur10.joint_limits[ur10.joint_names.index("elbow_joint")])
    # moving a joint moves its links as the URDF's forward kinematics says
    q = articulations.joints[0].copy()
    q[1] += 0.3
    for joint, value in zip(actuated, q):
        data.qpos[model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"ur10_01/{joint}")]] = value
    mujoco.mj_kinematics(model, data)
    full = ur10.nominal.copy()
    full[ur10.actuated] = q
    expected = registrations.transforms[0] @ link_transforms(ur10, full)
    wrist = ur10.link_names.index("wrist_3_link")
    body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "ur10_01/wrist_3_link")
    np.testing.assert_allclose(data.xpos[body], expected[wrist, :3, 3], atol=1e-9)
    assert any(name.startswith("link_ur10_") for name in files)


def test_mjcf_slide_joint_and_mimic_follower():
    """A prismatic joint becomes a slide, a mimic joint follows its leader through an equality."""
    from mrg_pipeline.artefacts import KinematicModel

    box = trimesh.creation.box((0.1, 0.1, 0.1))
    vertices = np.vstack([box.vertices] * 3)
    faces = np.vstack([box.faces + 8 * k for k in range(3)])
    origins = np.tile(np.eye(4), (2, 1, 1))
    origins[:, 2, 3] = 0.3
    kinematics = KinematicModel(
        "gripper", ["base", "slider", "finger"], ["lift", "finger_joint"], ["prismatic", "revolute"], [0, 1], [1, 2],
        origins, [[0, 0, 1], [1, 0, 0]], [[0.0, 0.5], [-1.0, 1.0]], [-1, 0], [1.0, 2.0], [0.0, 0.0], [0.1, 0.2],
        vertices, faces, np.repeat([0, 1, 2], 8), vertices, np.tile([0, 0, 1.0], (24, 1)), np.repeat([0, 1, 2], 8))
    q = np.array([0.25])
    full = np.array([0.25, 0.5])
    pose = make_transform(yaw_rotation(0.3), [1.0, 2.0, 0.0])
    frames = pose @ link_transforms(kinematics, full)
    articulations = Articulations(["lift"], kinematics.link_names, q[None], frames[None], np.zeros((1, 3)),
                                  np.zeros((1, 3)), [1.0], [True], ["fitted"])
    registrations = Registrations(pose[None], [0.9], [0.7], [0.004], [100])
    model = TriangleMesh(*posed_mesh(kinematics, full), name="gripper")
    scene = PointCloud(np.random.default_rng(1).uniform([0, 0, 0], [3, 3, 0.01], (500, 3)))
    files = export_sim(ExportSimConfig(), [registrations], scene, [model], articulations=articulations,
                       kinematics=kinematics)["files"].files
    compiled = _compiled(files)
    data = mujoco.MjData(compiled)
    mujoco.mj_kinematics(compiled, data)
    lift = mujoco.mj_name2id(compiled, mujoco.mjtObj.mjOBJ_JOINT, "gripper_01/lift")
    assert compiled.jnt_type[lift] == mujoco.mjtJoint.mjJNT_SLIDE
    np.testing.assert_allclose(compiled.jnt_range[lift], [0.0, 0.5])
    for k, link in enumerate(kinematics.link_names[1:], start=1):
        body = mujoco.mj_name2id(compiled, mujoco.mjtObj.mjOBJ_BODY, f"gripper_01/{link}")
        np.testing.assert_allclose(data.xpos[body], frames[k, :3, 3], atol=1e-9)
    assert compiled.neq == 1 and compiled.eq_type[0] == mujoco.mjtEq.mjEQ_JOINT
    np.testing.assert_allclose(compiled.eq_data[0, :2], [0.0, 2.0])


def test_mcap_has_a_frame_per_link_and_a_mesh_entity_per_link(ur10):
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    from mrg_pipeline.geometry import quaternion_to_rotation

    files, registrations, articulations = _sim_files(ur10)
    reader = make_reader(io.BytesIO(files["scene.mcap"]), decoder_factories=[DecoderFactory()])
    tf, entities = {}, {}
    for _, channel, _, message in reader.iter_decoded_messages():
        if channel.topic == "/tf":
            tf[message.child_frame_id] = message
        elif channel.topic == "/models":
            entities.update({entity.id: entity for entity in message.entities})

    def world(frame):
        chain = np.eye(4)
        while frame != "scene":
            message = tf[frame]
            r, t = message.rotation, message.translation
            chain = make_transform(quaternion_to_rotation([r.x, r.y, r.z, r.w]), [t.x, t.y, t.z]) @ chain
            frame = message.parent_frame_id
        return chain

    for index, name in enumerate(["ur10_01", "ur10_02"]):
        assert not entities[name].triangles and entities[name].texts  # the label; the links carry meshes
        for k, link in enumerate(ur10.link_names):
            np.testing.assert_allclose(world(f"{name}/{link}"), articulations.link_transforms[index, k], atol=1e-6)
        assert tf["ur10_01/shoulder_link"].parent_frame_id == "ur10_01/base_link"
        assert entities[f"{name}/shoulder_link"].frame_id == f"{name}/shoulder_link"
        assert entities[f"{name}/shoulder_link"].triangles


def test_residual_leaves_out_the_links_at_their_fitted_frames(ur10):
    registrations, articulations, model, _ = _fit(ur10)
    full = ur10.nominal.copy()
    full[ur10.actuated] = articulations.joints[0]
    vertices, faces = posed_mesh(ur10, full)
    points, _ = trimesh.sample.sample_surface(trimesh.Trimesh(vertices, faces, process=False), 4000, seed=2)
    world = points @ POSES[0][:3, :3].T + POSES[0][:3, 3]
    scene = PointCloud(world)

    def residual(*inputs):
        files = export_scene(ExportConfig(), [registrations], scene, [model], *inputs)["files"].files
        header = files["residual.ply"].split(b"end_header")[0].decode()
        return int(next(line.split()[-1] for line in header.splitlines() if line.startswith("element vertex")))

    assert residual(articulations, ur10) == 0
    assert residual() > 200  # the rigid model at the nominal configuration misses the moved arm
    files = export_sim(ExportSimConfig(), [registrations], scene, [model], articulations=articulations,
                       kinematics=ur10)["files"].files
    assert "residual_scan" not in _compiled(files).names.decode()
