"""plugins.benchmark.posed: the figures of a fitted instance against its ground truth."""

from __future__ import annotations

import math

import numpy as np

from mrg_pipeline.artefacts import Articulations, GroundTruth, Metrics, PointCloud, Registrations
from mrg_pipeline.geometry import make_transform, yaw_rotation
from plugins.benchmark.posed import scene_figures, summary
from plugins.io.urdf import link_transforms, read_urdf_kinematics

from ..articulate.test_base_yaw import ROBOT, SHAPED


def _robot(tmp_path):
    path = tmp_path / "arm.urdf"
    path.write_text(ROBOT.format(base=SHAPED))
    return read_urdf_kinematics(str(path), joints={"pan": 0.0, "lift": 0.2}, name="arm", samples=6000)


def _case(kinematics, fitted_q):
    pose = make_transform(yaw_rotation(0.3), [1.0, 2.0, 0.0])
    true_q = np.array([0.1, 0.3])
    full = kinematics.nominal.copy()
    full[kinematics.actuated] = true_q
    true_frames = pose @ link_transforms(kinematics, full)
    # the scan: the robot's own samples at its true pose, labelled with its row
    link = kinematics.sample_link
    points = np.einsum("pij,pj->pi", true_frames[link, :3, :3], kinematics.samples) + true_frames[link, :3, 3]
    scene = PointCloud(points, labels=np.zeros(len(points), np.int32))
    full[kinematics.actuated] = fitted_q
    frames = pose @ link_transforms(kinematics, full)
    articulations = Articulations(["pan", "lift"], kinematics.link_names, fitted_q[None], frames[None],
                                  np.zeros((1, 3)), np.zeros((1, 3)), [1.0], [True], ["fitted"])
    registrations = Registrations(pose[None], [1.0], [1.0], [0.0], [1])
    metrics = Metrics({}, np.zeros(1), np.zeros(1), np.zeros(1, np.int64))
    record = {"scene_id": "test_00000", "tier": "easy", "robot": "arm", "joint_names": ["pan", "lift"],
              "joints": [true_q.tolist()]}
    return scene_figures(kinematics, articulations, registrations, registrations, metrics,
                         GroundTruth(pose[None], [1.0]), scene, record, 200, 50)


def test_a_perfect_fit_scores_zero_and_lies_on_the_scan(tmp_path):
    kinematics = _robot(tmp_path)
    [entry] = _case(kinematics, np.array([0.1, 0.3]))
    np.testing.assert_allclose(entry["error"], 0.0, atol=1e-12)
    assert min(entry["child_points"]) >= 200
    result = summary([entry], 200)
    assert result["joint_error_deg"]["median"] < 1e-9
    assert result["surface_within_1cm"]["fitted"] == 1.0 and result["surface_within_1cm"]["truth"] == 1.0


def test_a_joint_off_by_five_degrees_is_measured_and_its_link_leaves_the_scan(tmp_path):
    kinematics = _robot(tmp_path)
    [entry] = _case(kinematics, np.array([0.1, 0.3 + math.radians(5)]))
    assert abs(math.degrees(entry["error"][1]) - 5.0) < 1e-9
    result = summary([entry], 200)
    assert abs(result["joint_error_deg"]["max"] - 5.0) < 1e-9
    assert result["surface_within_1cm"]["fitted"] == 0.0  # a 0.6 m boom 5 deg off is 5 cm off at its tip
