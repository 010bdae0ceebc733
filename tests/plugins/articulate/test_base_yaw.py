"""The base's yaw about the first joint's axis against that joint's angle (one degree of freedom on a
round base): a base with a shape of its own fixes the split; a round one keeps the rigid pose's."""

from __future__ import annotations

import numpy as np
import pytest

from mrg_pipeline.artefacts import PointCloud, Registrations
from mrg_pipeline.geometry import make_transform, yaw_rotation
from plugins.articulate.articulate import ArticulateConfig, articulate
from plugins.articulate import fit as fit_module
from plugins.io.urdf import read_urdf_kinematics

from .scans import scan_robot

ROBOT = """<?xml version="1.0"?>
<robot name="arm">
  <link name="base"><visual><origin xyz="0 0 0.1"/><geometry>{base}</geometry></visual></link>
  <link name="column"><visual><origin xyz="0.12 0 0.3"/><geometry><box size="0.12 0.12 0.6"/></geometry></visual>
  </link>
  <link name="boom"><visual><origin xyz="0.3 0 0"/><geometry><box size="0.6 0.1 0.1"/></geometry></visual></link>
  <joint name="pan" type="revolute">
    <parent link="base"/><child link="column"/><origin xyz="0 0 0.2"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="1" velocity="1"/>
  </joint>
  <joint name="lift" type="revolute">
    <parent link="column"/><child link="boom"/><origin xyz="0.12 0 0.6"/><axis xyz="0 1 0"/>
    <limit lower="-1.5" upper="1.5" effort="1" velocity="1"/>
  </joint>
</robot>
"""
SHAPED = '<box size="0.7 0.3 0.2"/>'
ROUND = '<cylinder radius="0.2" length="0.2"/>'
TURN = 0.5  # rad: the arm's pan differs from the model file's by this much


def _robot(tmp_path, base: str):
    path = tmp_path / "arm.urdf"
    path.write_text(ROBOT.format(base=base))
    return read_urdf_kinematics(str(path), joints={"pan": 0.0, "lift": 0.2}, name="arm", samples=6000)


def _fit(model, seed=0, **config):
    """A scan of the arm with its pan turned by TURN; the rigid registration aligned the arm, so its
    yaw is TURN off (what the rigid pipeline gives). Returns (scan, fitted transform, fitted q)."""
    rng = np.random.default_rng(seed)
    q = np.array([TURN, 0.25])
    scan = scan_robot(model, rng, q=q, spacing=0.008, noise=0.001, base_error_m=0.0, base_error_deg=0.0, stations=3)
    prior = scan.pose @ make_transform(yaw_rotation(TURN), np.zeros(3))
    cloud = PointCloud(scan.points, normals=scan.normals)
    registrations = Registrations(prior[None], [1.0], [1.0], [0.005], [1000])
    out = articulate(ArticulateConfig(**config), registrations, model, [cloud])
    return scan, out["registrations"].transforms[0], out["articulations"].joints[0]


def _yaw_error_deg(a, b) -> float:
    relative = np.linalg.inv(a) @ b
    return float(np.rad2deg(abs(np.arctan2(relative[1, 0], relative[0, 0]))))


def test_a_shaped_base_fixes_its_yaw_and_the_pan_joint(tmp_path):
    model = _robot(tmp_path, SHAPED)
    scan, transform, q = _fit(model)
    assert _yaw_error_deg(scan.pose, transform) < 1.0
    assert abs(q[0] - TURN) < np.deg2rad(1.0)


def test_without_the_yaw_sweep_the_loose_yaw_prior_still_fixes_the_split(tmp_path, monkeypatch):
    """What each part does: without the sweep, the fine fit turns a shaped base by itself where the
    prior holds the turn about the first joint's axis loosely (here 1 rad, for a split 0.5 rad
    off); held as tightly as the other rotations it stays at the rigid registration's yaw."""
    model = _robot(tmp_path, SHAPED)
    monkeypatch.setattr(fit_module, "_base_yaw", lambda model, scan, correction, q, settings, bounds: (None, q))
    scan, transform, q = _fit(model, prior_yaw_rad=1.0)
    assert _yaw_error_deg(scan.pose, transform) < 2.0
    scan, transform, q = _fit(model, prior_yaw_rad=ArticulateConfig().prior_rotation_rad)
    assert _yaw_error_deg(scan.pose, transform) > 10.0


def test_a_round_base_keeps_the_rigid_split_and_the_shoulder_pose(tmp_path):
    model = _robot(tmp_path, ROUND)
    scan, transform, q = _fit(model)
    # base yaw and pan are one degree of freedom: their sum (the column's pose) is what the scan fixes
    assert _yaw_error_deg(scan.pose, transform) == pytest.approx(np.rad2deg(TURN), abs=3.0)
    column = transform @ make_transform(yaw_rotation(q[0]), [0, 0, 0.2])
    truth = scan.pose @ make_transform(yaw_rotation(TURN), [0, 0, 0.2])
    assert _yaw_error_deg(truth, column) < 1.0
