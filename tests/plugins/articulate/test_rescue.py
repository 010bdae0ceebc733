"""The filter's candidates (rigid fits whose surroundings the rigid model does not explain) become
instances once their joints are fitted, judged by the filter's own explained-scene bound."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.spatial import cKDTree

from mrg_pipeline.artefacts import PointCloud, Registrations
from plugins.articulate.articulate import ArticulateConfig, articulate
from plugins.articulate.rescue import PosedSurface
from plugins.io.urdf import link_transforms

from . import scans
from .scans import scan_robot, ur10_model


@pytest.fixture(scope="module")
def ur10():
    return ur10_model()


@pytest.fixture(scope="module")
def model_cloud(ur10):
    """The UR10 at its nominal configuration as the fine model cloud preprocess makes (1 cm voxels)."""
    return scans.model_cloud(ur10)


@pytest.fixture(scope="module")
def posed_scan(ur10):
    """A UR10 with its shoulder and elbow far from the model file's (the rigid model covers the base
    and the upper arm at best)."""
    q = ur10.nominal[ur10.actuated].copy()
    names = [ur10.joint_names[j] for j in ur10.actuated]
    q[names.index("shoulder_lift_joint")] += 0.6
    q[names.index("elbow_joint")] -= 0.6
    q[names.index("wrist_1_joint")] += 0.5
    return scan_robot(ur10, np.random.default_rng(3), q=q, base_error_m=0.02, base_error_deg=3.0)


def _candidates(transforms) -> Registrations:
    count = len(transforms)
    return Registrations(np.asarray(transforms), np.full(count, 0.3), np.full(count, 0.3), np.full(count, 0.01),
                         np.full(count, 500))


def test_posed_surface_at_the_nominal_frames_is_the_model_cloud(ur10, model_cloud):
    scene = np.random.default_rng(0).uniform(-1, 1, (500, 3))
    surface = PosedSurface(ur10, model_cloud, scene, cKDTree(scene), ArticulateConfig())
    placed, normals = surface.place(link_transforms(ur10, ur10.nominal))
    np.testing.assert_allclose(placed, model_cloud.points.astype(np.float64) + model_cloud.origin, atol=1e-5)
    np.testing.assert_allclose(normals, model_cloud.normals, atol=1e-5)


def test_a_posed_arm_the_filter_rejected_becomes_an_instance(ur10, model_cloud, posed_scan):
    scan = posed_scan
    cloud = PointCloud(scan.points, normals=scan.normals)
    empty = Registrations.empty()
    out = articulate(ArticulateConfig(), empty, ur10, [cloud], [_candidates([scan.prior])], [model_cloud])
    found = out["articulations"]
    assert len(out["registrations"]) == 1 and found.fitted.tolist() == [True]
    assert found.status[0].startswith("fitted: a candidate")
    pose = out["registrations"].transforms[0]
    assert np.linalg.norm(pose[:3, 3] - scan.pose[:3, 3]) < 0.01
    assert 0.3 < out["registrations"].overlap[0] <= 1 and 0 < out["registrations"].scores[0] <= 1
    # the rigid model, even at the true base pose, covers a fraction of what the fitted arm does
    local = scan.points - cloud.origin
    rigid = PosedSurface(ur10, model_cloud, local, cKDTree(local), ArticulateConfig())
    truth = scan.pose.copy()
    truth[:3, 3] -= cloud.origin
    assert rigid.judge(truth @ link_transforms(ur10, ur10.nominal), truth[:3, 2]).overlap \
        < 0.5 * out["registrations"].overlap[0]
    # switched off, or without the model cloud, the candidate stays out
    off = articulate(dataclasses.replace(ArticulateConfig(), rescue_candidates=False), empty, ur10, [cloud],
                     [_candidates([scan.prior])], [model_cloud])
    assert len(off["registrations"]) == 0
    assert len(articulate(ArticulateConfig(), empty, ur10, [cloud], [_candidates([scan.prior])])["registrations"]) == 0


def test_a_candidate_on_a_found_instance_is_not_added_again(ur10, model_cloud, posed_scan):
    scan = posed_scan
    cloud = PointCloud(scan.points, normals=scan.normals)
    found = Registrations(scan.prior[None], np.ones(1), np.ones(1), np.full(1, 0.005), np.full(1, 1000))
    out = articulate(ArticulateConfig(), found, ur10, [cloud], [_candidates([scan.prior, scan.prior])], [model_cloud])
    assert len(out["registrations"]) == 1 and out["articulations"].status[0] == "fitted"


def test_a_candidate_on_clutter_stays_out(ur10, model_cloud):
    """A candidate standing in a box of clutter: no configuration explains it."""
    rng = np.random.default_rng(1)
    box = rng.uniform([-0.6, -0.6, 0.0], [0.6, 0.6, 1.2], (60_000, 3))
    floor = np.c_[rng.uniform(-1.5, 1.5, (30_000, 2)), np.zeros(30_000)]
    points = np.vstack([box, floor])
    cloud = PointCloud(points, normals=np.tile([0.0, 0.0, 1.0], (len(points), 1)))
    out = articulate(ArticulateConfig(), Registrations.empty(), ur10, [cloud], [_candidates([np.eye(4)])],
                     [model_cloud])
    assert len(out["registrations"]) == 0
