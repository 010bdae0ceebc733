"""The articulate stage: joint angles of a scanned UR10, rigid models passing through, the batched FK."""

from __future__ import annotations

import numpy as np
import pytest

from mrg_pipeline.artefacts import Articulations, KinematicModel, PointCloud, Registrations
from mrg_pipeline.codecs import read_artefacts, write_artefacts
from plugins.articulate.articulate import ArticulateConfig, KinematicsConfig, articulate, load_kinematics
from plugins.articulate.fk import KinematicChain
from plugins.io.urdf import link_transforms
from plugins.synth.robots import BUILTIN_ROBOTS, resolve_urdf

from .scans import UR10_HOME, scan_robot, ur10_model



@pytest.fixture(scope="module")
def ur10():
    return ur10_model()


def _registrations(transforms) -> Registrations:
    count = len(transforms)
    return Registrations(np.asarray(transforms), np.ones(count), np.ones(count), np.full(count, 0.005),
                         np.full(count, 1000))


def _rotation_deg(a, b) -> float:
    d = np.linalg.inv(a) @ b
    return float(np.rad2deg(np.arccos(np.clip((np.trace(d[:3, :3]) - 1) / 2, -1, 1))))


def test_batched_chain_matches_yourdfpy(ur10):
    import yourdfpy

    from plugins.io.urdf import _handler

    path = resolve_urdf(BUILTIN_ROBOTS["ur10"])
    reference = yourdfpy.URDF.load(str(path), filename_handler=_handler(path, ()), build_scene_graph=True,
                                   load_meshes=False)
    q = np.random.default_rng(3).uniform(-2, 2, len(ur10.actuated))
    reference.update_cfg(dict(zip([ur10.joint_names[j] for j in ur10.actuated], q)))
    frames = KinematicChain(ur10)(q)
    full = ur10.nominal.copy()
    full[ur10.actuated] = q
    numpy_frames = link_transforms(ur10, full)
    for index, link in enumerate(ur10.link_names):
        expected = reference.get_transform(link, reference.base_link)
        np.testing.assert_allclose(frames[index], expected, atol=1e-9)
        np.testing.assert_allclose(numpy_frames[index], expected, atol=1e-9)
    # batched: one call, every configuration
    batch = KinematicChain(ur10)(np.stack([q, q * 0.5]))
    assert batch.shape == (2, len(ur10.link_names), 4, 4)
    np.testing.assert_allclose(batch[0], frames, atol=1e-12)
    np.testing.assert_allclose(batch[1], KinematicChain(ur10)(q * 0.5), atol=1e-12)


@pytest.mark.parametrize("seed", [0, 7])
def test_fits_the_joint_angles_of_a_scanned_ur10(ur10, seed):
    """A UR10 at a random configuration (+-0.35 rad per joint from home, wrists +-0.7), scanned from
    two stations with 2 mm range noise, its registration 3 cm / 2 deg off: every joint whose link
    holds >= 200 scan points within 3 deg, the base translation better than the prior's."""
    scan = scan_robot(ur10, np.random.default_rng(seed))
    cloud = PointCloud(scan.points, normals=scan.normals)
    out = articulate(ArticulateConfig(), _registrations([scan.prior]), ur10, [cloud])
    found = out["articulations"]
    assert found.fitted.tolist() == [True] and found.status == ["fitted"]
    error = np.rad2deg(np.abs(found.joints[0] - scan.q))
    points = np.bincount(scan.labels[scan.labels >= 0], minlength=len(ur10.link_names))
    observed = points[ur10.joint_child[ur10.actuated]] >= 200
    assert observed.sum() >= 4
    assert np.all(error[observed] <= 3.0), (error, observed)
    fitted_pose = out["registrations"].transforms[0]
    prior_error = np.linalg.norm(scan.prior[:3, 3] - scan.pose[:3, 3])
    assert np.linalg.norm(fitted_pose[:3, 3] - scan.pose[:3, 3]) < 0.5 * prior_error
    # the base's own yaw is the first joint's (a round base): only the sum of both is measured
    assert _rotation_deg(fitted_pose, scan.pose) <= _rotation_deg(scan.prior, scan.pose) + 0.5
    # per link: scan points and a residual near the scan's noise where there are points
    assert found.link_points[0].sum() > 0.5 * (scan.labels >= 0).sum()
    busy = found.link_points[0] >= 200
    assert np.all(found.link_rms[0][busy] < 0.006)
    assert 0.5 < found.confidence[0] <= 1.0
    # link frames: the fitted configuration on the fitted base
    full = ur10.nominal.copy()
    full[ur10.actuated] = found.joints[0]
    np.testing.assert_allclose(found.link_transforms[0], fitted_pose @ link_transforms(ur10, full), atol=1e-9)


def test_mesh_model_passes_through_unchanged():
    rng = np.random.default_rng(0)
    cloud = PointCloud(rng.uniform(-1, 1, (2000, 3)))
    pose = np.eye(4)
    pose[:3, 3] = (0.3, -0.2, 0.0)
    registrations = _registrations([pose, np.eye(4)])
    out = articulate(ArticulateConfig(), registrations, KinematicModel.none("box"), [cloud])
    np.testing.assert_array_equal(out["registrations"].transforms, registrations.transforms)
    np.testing.assert_array_equal(out["registrations"].scores, registrations.scores)
    found = out["articulations"]
    assert len(found) == 2 and not found.fitted.any() and found.joints.shape == (2, 0)
    assert all(s.startswith("rigid: the model has no joints") for s in found.status)


def test_instance_without_scan_points_keeps_its_rigid_pose(ur10):
    cloud = PointCloud(np.random.default_rng(0).uniform(-1, 1, (3000, 3)) + [20.0, 0, 0])
    registrations = _registrations([np.eye(4)])
    out = articulate(ArticulateConfig(), registrations, ur10, [cloud])
    found = out["articulations"]
    assert not found.fitted[0] and found.status[0].startswith("rigid: 0 scan points within reach")
    np.testing.assert_array_equal(out["registrations"].transforms, registrations.transforms)
    np.testing.assert_allclose(found.joints[0], ur10.nominal[ur10.actuated])
    # its links still have frames: the nominal configuration on the rigid pose
    np.testing.assert_allclose(found.link_transforms[0], link_transforms(ur10, ur10.nominal), atol=1e-12)


def test_only_the_kinematic_models_instances_are_fitted(ur10):
    cloud = PointCloud(np.zeros((10, 3)))
    registrations = Registrations(np.stack([np.eye(4)] * 2), np.ones(2), np.ones(2), np.zeros(2),
                                  np.ones(2, np.int64), model_index=[1, 1])
    found = articulate(ArticulateConfig(model=0), registrations, ur10, [cloud])["articulations"]
    assert found.status == ["rigid: another model's instance"] * 2
    assert found.model_index.tolist() == [1, 1]


def test_bad_settings_fail_naming_the_parameter(ur10):
    with pytest.raises(ValueError, match="articulate.inlier_distance must be > 0"):
        articulate(ArticulateConfig(inlier_distance=0.0), _registrations([np.eye(4)]), ur10,
                   [PointCloud(np.zeros((5, 3)))])


def test_load_kinematics_of_a_mesh_and_of_a_list(tmp_path, ur10):
    assert not load_kinematics(KinematicsConfig(path=str(tmp_path / "arm.stl")))["kinematics"].articulated
    assert load_kinematics(KinematicsConfig(path=None))["kinematics"].link_names == []
    path = str(resolve_urdf(BUILTIN_ROBOTS["ur10"]))
    model = load_kinematics(KinematicsConfig(path=[str(tmp_path / "x.stl"), path], model=1,
                                             name=["x", "ur10"]))["kinematics"]
    assert model.name == "ur10" and model.articulated
    np.testing.assert_array_equal(model.nominal, np.zeros(len(ur10.joint_names)))
    # several models are each read by load_model at q = 0: a nominal configuration would not match it
    with pytest.raises(ValueError, match="input.urdf.joints sets the nominal configuration of a single-model"):
        load_kinematics(KinematicsConfig(path=[str(tmp_path / "x.stl"), path], model=1, joints=UR10_HOME))
    single = load_kinematics(KinematicsConfig(path=path, joints=UR10_HOME))["kinematics"]
    np.testing.assert_array_equal(single.nominal, ur10.nominal)


def test_articulations_codec_roundtrip_with_link_frames(tmp_path):
    frames = np.tile(np.eye(4), (2, 3, 1, 1))
    frames[1, 2, :3, 3] = (1, 2, 3)
    value = Articulations(["j1"], ["a", "b", "c"], [[0.1], [0.2]], frames, [[np.nan, 0.001, 0.002]] * 2,
                          [[0, 10, 20]] * 2, [0.9, 0.8], [True, False], ["fitted", "rigid: why"])
    path = tmp_path / "entry.mcap"
    with open(path, "wb") as stream:
        write_artefacts(stream, {"articulations": value}, {"name": "articulate"})
    back = read_artefacts(path)["articulations"]
    np.testing.assert_array_equal(back.link_transforms, frames)
    np.testing.assert_array_equal(back.link_rms, value.link_rms)
    assert back.status == value.status and back.fitted.tolist() == [True, False]
    from mcap.reader import make_reader

    with open(path, "rb") as stream:
        children = [__import__("json").loads(m.data)["child_frame_id"]
                    for _, _, m in make_reader(stream).iter_messages(topics=["/articulations/tf"])]
    assert children == [f"instance_{i:02d}/{link}" for i in (1, 2) for link in "abc"]


def _tilted(pose: np.ndarray, degrees: float, axis) -> np.ndarray:
    """``pose`` turned by ``degrees`` about a horizontal world ``axis`` through its origin."""
    from scipy.spatial.transform import Rotation

    turn = np.eye(4)
    turn[:3, :3] = Rotation.from_rotvec(np.radians(degrees) * np.asarray(axis, float)).as_matrix()
    out = pose.copy()
    out[:3, :3] = turn[:3, :3] @ pose[:3, :3]
    return out


def _lean_deg(pose: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip(pose[2, 2], -1.0, 1.0))))


@pytest.mark.parametrize("level_start_deg, upright", [(30.0, True), (0.0, False)])
def test_a_rigid_fit_leaning_with_the_arm_is_stood_upright(ur10, level_start_deg, upright):
    """A posed UR10 standing on the floor whose rigid registration leans 12 deg (the rigid model
    tilted to meet the arm): with the levelled start the fitted base stands within 1.5 deg of the
    vertical and its joints are found; without it the base prior keeps most of the lean."""
    rng = np.random.default_rng(11)
    q = np.clip(ur10.nominal[ur10.actuated] + np.array([0.3, 0.45, -0.5, 0.5, 0.4, 0.3]),
                *ur10.joint_limits[ur10.actuated].T)
    scan = scan_robot(ur10, rng, q=q, base_error_m=0.0, base_error_deg=0.0)
    leaning = _tilted(scan.pose, 12.0, [0.6, 0.8, 0.0])
    cloud = PointCloud(scan.points, normals=scan.normals)
    out = articulate(ArticulateConfig(level_start_deg=level_start_deg), _registrations([leaning]), ur10, [cloud])
    fitted = out["registrations"].transforms[0]
    if upright:
        assert out["articulations"].fitted.tolist() == [True]
        assert _lean_deg(fitted) <= 1.5
        assert np.linalg.norm(fitted[:3, 3] - scan.pose[:3, 3]) < 0.02
        error = np.rad2deg(np.abs(out["articulations"].joints[0] - scan.q))
        assert np.median(error) <= 3.0, error
    else:
        assert _lean_deg(fitted) > 4.0


@pytest.mark.parametrize("search_range_max, found", [(1.6, True), (0.0, False)])
def test_a_joint_beyond_the_search_range_is_searched_again_further(ur10, search_range_max, found):
    """The UR10's shoulder 1.2 rad from its home value, beyond the +-0.8 rad search range: the fit
    leaves it at the range's edge, searches it again within +-1.6 rad and finds it (and the joints
    after it) within 3 deg; without the second search it stays at the edge, 20+ deg off."""
    rng = np.random.default_rng(4)
    q = ur10.nominal[ur10.actuated].copy()
    q[1] -= 1.2
    scan = scan_robot(ur10, rng, q=np.clip(q, *ur10.joint_limits[ur10.actuated].T))
    cloud = PointCloud(scan.points, normals=scan.normals)
    out = articulate(ArticulateConfig(search_range_max=search_range_max), _registrations([scan.prior]), ur10, [cloud])
    error = np.rad2deg(np.abs(out["articulations"].joints[0] - scan.q))
    if found:
        assert np.all(error[:5] <= 3.0), error      # wrist_3's flange is round: its angle is not observed
    else:
        assert error[1] > 20.0, error
