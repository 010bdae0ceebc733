"""The arm catalogue loads from installed packages; posed arms stay within limits and above the floor."""

import xml.etree.ElementTree as ET

import numpy as np
import pytest

from plugins.synth.articulation import SPREADS, arm_model
from plugins.synth.catalogue import CATALOGUE, arm_size, families, joint_limits, main, size_class
from plugins.synth.robots import is_builtin, load_robot, resolve_urdf


def test_a_dozen_families_from_cobots_to_large_industrial_arms():
    assert len(families()) >= 12
    assert {"ur", "franka", "xarm", "kuka_iiwa", "kuka_kr", "abb_irb"} <= set(families())
    assert all(is_builtin(name) for name in CATALOGUE)
    packages = {entry.package for entry in CATALOGUE.values()}
    assert packages == {"example-robot-data", "pybullet_data", "rtb-data"}


def test_joint_limits_are_the_urdf_s():
    limits = joint_limits("kuka_kr16")
    root = ET.parse(resolve_urdf(CATALOGUE["kuka_kr16"].spec)).getroot()
    for joint in root.iter("joint"):
        if joint.get("type") == "revolute":
            limit = joint.find("limit")
            assert limits[joint.get("name")] == pytest.approx((float(limit.get("lower")), float(limit.get("upper"))))
    assert len(limits) == 6


def test_sizes_are_measured_and_ordered():
    kr3, kr16 = arm_size("kuka_kr3"), arm_size("kuka_kr16")
    assert kr3["height"] < kr16["height"] and kr3["radius"] < kr16["radius"]
    assert size_class("kuka_kr16") == "large" and size_class("kuka_kr3") == "small"
    # the home mesh of the posable model is the rigid builtin mesh
    rigid, _ = load_robot("kuka_kr16")
    assert kr16["height"] == pytest.approx(rigid[:, 2].max(), abs=1e-6)


def test_xacro_arm_loads_whole():
    model = arm_model(CATALOGUE["kuka_kr5_arc"].spec)
    vertices, faces = model.mesh(model.home)
    assert len(model.joint_names) == 6 and len(faces) > 1000
    assert vertices[:, 2].min() > -0.01 and 0.9 < vertices[:, 2].max() < 1.6


def test_posed_configurations_stay_in_limits_and_above_the_base_plane():
    model = arm_model(CATALOGUE["kuka_kr16"].spec)
    rng = np.random.default_rng(3)
    qs = np.array([model.sample_configuration(rng, SPREADS["large"]) for _ in range(8)])
    assert (qs >= model.limits[:, 0] - 1e-12).all() and (qs <= model.limits[:, 1] + 1e-12).all()
    assert np.abs(qs - model.home).max() > 0.3          # large spread moves joints
    assert all(model.admissible(q) for q in qs)
    for q in qs:
        assert model.mesh(q)[0][:, 2].min() > -0.01
    again = np.array([model.sample_configuration(np.random.default_rng(3), SPREADS["large"])])
    assert np.array_equal(again[0], qs[0])               # a function of the rng
    assert np.array_equal(model.sample_configuration(rng, 0.0), model.home)


def test_a_configuration_through_the_floor_is_rejected():
    model = arm_model(CATALOGUE["kuka_kr16"].spec)
    q = model.home.copy()
    q[model.joint_names.index("joint_a2")] = 0.3         # upper arm tipped forward past level
    q[model.joint_names.index("joint_a3")] = 1.5         # forearm pointing down into the floor
    assert model.mesh(q)[0][:, 2].min() < -0.05
    assert not model.admissible(q)


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(CATALOGUE))
def test_every_catalogue_arm_loads_and_poses(name):
    model = arm_model(CATALOGUE[name].spec)
    vertices, faces = model.mesh(model.home)
    assert 500 < len(faces) <= 200_000 and np.isfinite(vertices).all()
    assert vertices[:, 2].min() > -0.05
    assert model.admissible(model.home)
    q = model.sample_configuration(np.random.default_rng(0), SPREADS["medium"])
    assert model.admissible(q)


def test_catalogue_table_prints(capsys):
    import plugins.synth.catalogue as catalogue

    saved = catalogue._ENTRIES
    catalogue._ENTRIES = [CATALOGUE["kuka_kr16"]]
    try:
        assert main([]) == 0
    finally:
        catalogue._ENTRIES = saved
    out = capsys.readouterr().out
    assert "kuka_kr16" in out and "rtb-data" in out and "large" in out


def test_self_contact_rejects_folded_arms():
    model = arm_model(CATALOGUE["panda"].spec)
    rng = np.random.default_rng(0)
    amplitude = np.where(model.fixed, 0.0, np.where(model.wrist, 2.0, 1.0)) * SPREADS["large"]
    rejected = 0
    for _ in range(200):
        q = np.clip(model.home + amplitude * rng.uniform(-1, 1, len(model.home)), model.limits[:, 0], model.limits[:, 1])
        if model.mesh(q)[0][:, 2].min() > -0.004 and not model.admissible(q):
            rejected += 1            # above the floor, so rejected for a contact between links
    assert 0 < rejected < 40
    assert model.admissible(model.home)
