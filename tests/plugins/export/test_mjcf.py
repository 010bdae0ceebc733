"""plugins.export.mjcf: scene.xml is MuJoCo's own writer output, compiled before it is written."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from plugins.export.common import stl_bytes
from plugins.export.mjcf import model_file, scene_mjcf, scene_spec


def _world(scenes, origin=np.zeros(3)):
    registrations = scenes.make_registrations(origin=origin)
    model = scenes.box_model()
    names = [f"ur10_{index + 1:02d}" for index in range(len(registrations))]
    colors = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    files = {model_file(["ur10"], 0): stl_bytes(model.vertices, model.faces)}
    return names, registrations.transforms, colors, files


def test_the_xml_reads_back_as_the_same_spec_and_restores_mujocos_precision(scenes):
    names, transforms, colors, files = _world(scenes, origin=np.array([500_000.0, 5_400_000.0, 300.0]))
    transforms = transforms.copy()
    transforms[0, :3, 3] += [1 / 3, 2 / 3, 1 / 7]  # digits that 6-digit numbers would round away
    xml = scene_mjcf(names, transforms, colors, ["ur10"], np.zeros(2, np.int64), None, 0.0, files).decode()
    assert xml.startswith('<?xml version="1.0" encoding="utf-8"?>\n<mujoco model="mrg_scene">')
    spec = mujoco.MjSpec.from_string(xml)
    spec.assets = files
    model = spec.compile()
    for name, transform in zip(names, transforms):
        body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)
        assert model.body_pos[body].tolist() == transform[:3, 3].tolist()  # bit-identical
    # The precision switch is MuJoCo's process-wide setting: back to its default afterwards.
    probe = mujoco.MjSpec()
    probe.worldbody.add_body(name="probe", pos=[1 / 3, 0, 0])
    assert 'pos="0.333333 0 0"' in probe.to_xml()


def test_a_world_mujoco_refuses_is_not_written(scenes):
    names, transforms, colors, files = _world(scenes)
    with pytest.raises(ValueError, match="export_sim: MuJoCo refuses scene.xml"):
        scene_mjcf(names, transforms, colors, ["ur10"], np.zeros(2, np.int64), None, 0.0, {})  # no model.stl


def test_spec_holds_one_welded_body_per_instance(scenes):
    names, transforms, colors, files = _world(scenes)
    spec = scene_spec(names, transforms, colors, ["ur10"], np.zeros(2, np.int64), None, None)
    assert [body.name for body in spec.bodies[1:]] == names
    assert not spec.joints and [geom.name for geom in spec.geoms] == names  # no floor asked for
