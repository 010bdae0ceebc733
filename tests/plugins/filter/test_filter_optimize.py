"""filter_optimize: merges duplicates, refines perturbed poses, rejects what the scan does not support."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mrg_pipeline.artefacts import InstanceHypotheses
from mrg_pipeline.geometry import make_transform
from plugins.filter.filter_optimize import FilterOptimizeConfig, filter_optimize


def _run(pre, transforms, **config):
    transforms = np.asarray(transforms).reshape(-1, 4, 4)
    hypotheses = InstanceHypotheses(transforms, np.ones(len(transforms)), np.full(len(transforms), 50))
    return filter_optimize(FilterOptimizeConfig(**config), hypotheses=hypotheses, model=pre["model_coarse"],
                           scene=pre["scene_coarse"], model_fine=pre["model_fine"], scene_fine=pre["scene_fine"])["registrations"]


def _perturb(pose, shift_m, angle_deg, rng):
    """pose moved by shift_m along a random direction and rotated angle_deg about a random axis
    through the model's base (the pose's own origin), world frame."""
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    direction = rng.normal(size=3)
    direction /= np.linalg.norm(direction)
    rotation = Rotation.from_rotvec(np.radians(angle_deg) * axis).as_matrix()
    return make_transform(np.eye(3), direction * shift_m) @ pose @ make_transform(rotation, np.zeros(3))


def test_refines_perturbed_poses(toy_preprocessed, toy_poses, pose_errors):
    rng = np.random.default_rng(0)
    start = np.stack([_perturb(p, 0.05, 3.0, rng) for p in toy_poses])
    te0, re0 = pose_errors(start, toy_poses)
    assert np.allclose(np.diag(te0), 0.05) and np.allclose(np.diag(re0), 3.0, atol=1e-6)
    out = _run(toy_preprocessed, start)
    assert len(out) == 3
    te, re = pose_errors(out.transforms, toy_poses)
    match = te.argmin(axis=1)
    assert sorted(match) == [0, 1, 2]
    assert te.min(axis=1).max() < 0.01
    assert re[np.arange(3), match].max() < 0.5
    assert (np.diff(out.scores) <= 0).all() and (out.scores > 0).all() and (out.scores <= 1).all()
    assert (out.rmse > 0).all() and (out.rmse < 0.01).all() and (out.inlier_counts > 0).all()


def test_point_to_point_icp_also_refines(toy_preprocessed, toy_poses, pose_errors):
    rng = np.random.default_rng(1)
    out = _run(toy_preprocessed, _perturb(toy_poses[1], 0.05, 3.0, rng), icp="point_to_point")
    te, re = pose_errors(out.transforms, toy_poses[[1]])
    assert len(out) == 1 and te[0, 0] < 0.01 and re[0, 0] < 0.5


def test_merges_near_identical_hypotheses(toy_preprocessed, toy_poses):
    rng = np.random.default_rng(2)
    twins = [_perturb(toy_poses[0], 0.005, 0.3, rng), _perturb(toy_poses[0], 0.005, 0.3, rng)]
    assert len(_run(toy_preprocessed, twins)) == 1


def test_duplicates_that_converge_after_refinement_are_merged(toy_preprocessed, toy_poses):
    # 30 cm apart: not duplicates by ADD before refinement (sim < 0.8), the same instance after.
    rng = np.random.default_rng(3)
    a = _perturb(toy_poses[2], 0.04, 2.0, rng)
    b = make_transform(np.eye(3), [0.3, 0.0, 0.0]) @ toy_poses[2]
    out = _run(toy_preprocessed, [a, b])
    assert len(out) == 1
    np.testing.assert_allclose(out.transforms[0][:3, 3], toy_poses[2][:3, 3], atol=0.01)


def test_rejects_hypotheses_without_overlap(toy_preprocessed, toy_poses):
    far = make_transform(np.eye(3), [30.0, 0.0, 0.0]) @ toy_poses[0]
    assert len(_run(toy_preprocessed, far)) == 0
    upside_down = toy_poses[1] @ make_transform(Rotation.from_euler("x", 180, degrees=True).as_matrix(), [0, 0, 0.6])
    out = _run(toy_preprocessed, [toy_poses[0], far, upside_down])
    assert len(out) == 1
    np.testing.assert_allclose(out.transforms[0], toy_poses[0], atol=0.01)


def test_empty_hypotheses_give_empty_registrations(toy_preprocessed):
    assert len(_run(toy_preprocessed, np.zeros((0, 4, 4)))) == 0


def test_bad_config_names_the_field(toy_preprocessed, toy_poses):
    with pytest.raises(ValueError, match="icp"):
        _run(toy_preprocessed, toy_poses[0], icp="generalized")
    with pytest.raises(ValueError, match="theta"):
        _run(toy_preprocessed, toy_poses[0], theta=1.5)


def test_model_origin_is_respected(toy_preprocessed, toy_poses, pose_errors):
    """Same world geometry with the model stored relative to a far origin: same world poses."""
    from mrg_pipeline.artefacts import PointCloud

    origin = np.array([-40.0, 25.0, 3.0])
    shifted = dict(toy_preprocessed)
    for name in ("model_coarse", "model_fine"):
        cloud = toy_preprocessed[name]
        shifted[name] = PointCloud(cloud.points.astype(np.float64) - origin, cloud.normals, origin=cloud.origin + origin)
    rng = np.random.default_rng(5)
    out = _run(shifted, _perturb(toy_poses[2], 0.03, 2.0, rng))
    te, re = pose_errors(out.transforms, toy_poses[[2]])
    assert len(out) == 1 and te[0, 0] < 0.01 and re[0, 0] < 0.5


def test_unexplained_ratio_counts_surfaces_running_alongside_the_model():
    from plugins.lib.explained import unexplained_ratio

    grid = np.stack(np.meshgrid(np.arange(0, 1, 0.01), np.arange(0, 1, 0.01)), -1).reshape(-1, 2)
    plane = np.column_stack([grid, np.zeros(len(grid))])
    distance, band = 0.015, 0.09
    assert unexplained_ratio(plane, plane, distance, band) == 0.0
    alongside = np.concatenate([plane, plane + [0, 0, 0.05]])    # another surface 5 cm off
    assert unexplained_ratio(plane, alongside, distance, band) == pytest.approx(1.0)
    beyond = np.concatenate([plane, plane + [0, 0, 0.2]])        # outside the band: not counted
    assert unexplained_ratio(plane, beyond, distance, band) == 0.0
    assert unexplained_ratio(plane, plane + [5.0, 0, 0], distance, band) == 0.0


def test_unexplained_ratio_leaves_out_the_mount_below_the_model_base():
    """With mount_clearance, scene points below the placed model's lowest point along its base
    axis + the clearance (the pedestal top it stands on, a wall plate) are not unexplained;
    a surface alongside the model above its base still is, and a turned model turns its axis."""
    from plugins.lib.explained import unexplained_ratio

    axis = np.arange(0, 0.3, 0.01)
    column = np.stack(np.meshgrid(axis, axis, indexing="ij"), -1).reshape(-1, 2)
    wall = np.column_stack([column[:, 0], np.zeros(len(column)), column[:, 1] + 0.02])   # the arm: a 30 cm sheet
    grid = np.stack(np.meshgrid(np.arange(-0.1, 0.4, 0.01), np.arange(-0.1, 0.1, 0.01)), -1).reshape(-1, 2)
    pedestal = np.column_stack([grid, np.full(len(grid), 0.015)])                        # its plate, just below
    distance, band, up = 0.015, 0.09, np.array([0.0, 0.0, 1.0])
    scene = np.concatenate([wall, pedestal])
    counted = unexplained_ratio(wall, scene, distance, band)
    assert counted > 0.5
    assert unexplained_ratio(wall, scene, distance, band, up, 0.0) == counted
    assert unexplained_ratio(wall, scene, distance, band, up, distance) == 0.0
    beside = np.concatenate([scene, wall + [0, 0.05, 0.0]])                                # a sheet 5 cm off
    assert unexplained_ratio(wall, beside, distance, band, up, distance) > 0.75
    turn = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])                  # hung on a wall
    assert unexplained_ratio(wall @ turn.T, scene @ turn.T, distance, band, turn @ up, distance) == 0.0


def _enveloped_scene(mesh, pose, offset):
    """The toy scene of one instance, plus (offset > 0) a copy of its surface pushed out along the
    normals by ``offset`` metres: a larger object around the model, as when a small arm is fitted
    into a larger robot."""
    import trimesh

    from mrg_pipeline.artefacts import PointCloud
    from plugins.preprocess.preprocess import PreprocessConfig, preprocess
    from tests.plugins.conftest import SCENE_ORIGIN, make_scene

    scene = make_scene(mesh, pose[None], clutter=False)
    points = scene.points.astype(np.float64)
    if offset > 0:
        tri = trimesh.Trimesh(mesh.vertices.astype(np.float64), mesh.faces, process=False)
        surface, faces = trimesh.sample.sample_surface(tri, int(tri.area / 0.008**2), seed=7)
        shell = np.asarray(surface) + offset * tri.face_normals[faces]
        points = np.concatenate([points, shell @ pose[:3, :3].T + pose[:3, 3] - SCENE_ORIGIN])
    return preprocess(PreprocessConfig(), scene=PointCloud(points, origin=SCENE_ORIGIN.copy()), model=mesh)


def test_a_low_overlap_fit_is_kept_only_where_the_scene_around_it_is_explained(toy_mesh, toy_poses):
    pose = toy_poses[0]
    clean = _enveloped_scene(toy_mesh, pose, 0.0)
    enveloped = _enveloped_scene(toy_mesh, pose, 0.04)
    # min_overlap 0.99 puts the true pose in the band the check decides.
    band = dict(min_overlap=0.99, min_overlap_explained=0.0)
    assert len(_run(clean, pose, **band)) == 1
    assert len(_run(enveloped, pose, **band)) == 0
    # Check off (min_overlap_explained >= min_overlap): overlap alone decides.
    assert len(_run(clean, pose, min_overlap=0.99, min_overlap_explained=0.99)) == 0
    assert len(_run(enveloped, pose, min_overlap=0.0, min_overlap_explained=0.0)) == 1
    # At the defaults the check applies at every overlap: this well-visible fit inside a larger
    # object goes too; with a fixed overlap above which overlap alone decides, it stays.
    assert len(_run(enveloped, pose)) == 0
    assert len(_run(clean, pose)) == 1
    assert len(_run(enveloped, pose, min_overlap=0.35)) == 1


def test_fits_rejected_only_by_the_explained_scene_bound_go_out_as_candidates(toy_mesh, toy_poses):
    pose = toy_poses[0]
    enveloped = _enveloped_scene(toy_mesh, pose, 0.04)
    hypotheses = InstanceHypotheses(pose[None], np.ones(1), np.full(1, 50))

    def run(**config):
        return filter_optimize(FilterOptimizeConfig(**config), hypotheses=hypotheses, model=enveloped["model_coarse"],
                               scene=enveloped["scene_coarse"], model_fine=enveloped["model_fine"],
                               scene_fine=enveloped["scene_fine"])

    out = run()
    assert len(out["registrations"]) == 0 and len(out["candidates"]) == 1
    candidate = out["candidates"]
    assert np.linalg.norm(candidate.transforms[0][:3, 3] - pose[:3, 3]) < 0.01
    assert candidate.overlap[0] >= FilterOptimizeConfig().min_overlap_explained
    assert candidate.scores[0] == candidate.overlap[0] and candidate.inlier_counts[0] > 0
    assert len(run(max_candidates=0)["candidates"]) == 0
    # a kept fit is no candidate, and neither is one below the overlap gate
    clean = _enveloped_scene(toy_mesh, pose, 0.0)
    kept = filter_optimize(FilterOptimizeConfig(), hypotheses=hypotheses, model=clean["model_coarse"],
                           scene=clean["scene_coarse"], model_fine=clean["model_fine"], scene_fine=clean["scene_fine"])
    assert len(kept["registrations"]) == 1 and len(kept["candidates"]) == 0
    assert len(run(min_overlap_explained=0.99)["candidates"]) == 0


def test_bad_explanation_config_names_the_field(toy_preprocessed, toy_poses):
    with pytest.raises(ValueError, match="min_overlap_explained"):
        _run(toy_preprocessed, toy_poses[0], min_overlap_explained=1.5)
    with pytest.raises(ValueError, match="explain_band_factor"):
        _run(toy_preprocessed, toy_poses[0], explain_band_factor=0.5)


def _second_fits(poses, rng, per_robot):
    """Each pose (J, 4, 4) and ``per_robot`` second fits of it: turned 75-180 degrees about its
    base and shifted up to 3 cm, as an estimator's weaker hypotheses of one robot are (too far
    apart for the first suppression, sim 0.6-0.76, but on the same robot's base and column).
    Returns (J x (1 + per_robot), 4, 4)."""
    out = []
    for pose in poses:
        out.append(pose)
        for _ in range(per_robot):
            yaw = Rotation.from_euler("z", rng.uniform(75, 180) * rng.choice([-1, 1]), degrees=True).as_matrix()
            out.append(pose @ make_transform(yaw, np.r_[rng.uniform(-0.03, 0.03, 2), 0.0]))
    return np.stack(out)


def _count_icp(monkeypatch):
    import plugins.filter.filter_optimize as module

    calls = {"wide": 0, "final": 0}
    for name, key in (("icp_model_to_scene", "wide"), ("icp_scene_to_model", "final")):
        original = getattr(module, name)

        def counted(*args, _original=original, _key=key, **kwargs):
            calls[_key] += 1
            return _original(*args, **kwargs)

        monkeypatch.setattr(module, name, counted)
    return calls


def test_second_fits_of_a_robot_are_not_refined_by_icp(toy_preprocessed, toy_poses, monkeypatch):
    # Many hypotheses of the same three robots: ICP runs about once per robot, not once per hypothesis.
    starts = _second_fits(toy_poses, np.random.default_rng(8), per_robot=6)
    calls = _count_icp(monkeypatch)
    out = _run(toy_preprocessed, starts)
    assert len(out) == 3
    assert calls["wide"] == calls["final"] == len(toy_poses), calls
    # Refining every survivor (the switch off) runs ICP on the second fits too: the test above
    # is not vacuous.
    calls["wide"] = calls["final"] = 0
    _run(toy_preprocessed, starts, refine_max_shared=1.0)
    assert calls["final"] >= 2 * len(toy_poses), calls


def test_dropping_second_fits_gives_the_registrations_of_refining_every_survivor(toy_preprocessed, toy_poses):
    rng = np.random.default_rng(9)
    starts = _second_fits(np.stack([_perturb(p, 0.03, 2.0, rng) for p in toy_poses]), rng, per_robot=4)
    dropped, everything = _run(toy_preprocessed, starts), _run(toy_preprocessed, starts, refine_max_shared=1.0)
    assert len(dropped) == len(everything) == 3
    for field in ("transforms", "scores", "overlap", "rmse", "inlier_counts"):
        np.testing.assert_array_equal(getattr(dropped, field), getattr(everything, field))


def test_bad_refine_max_shared_names_the_field(toy_preprocessed, toy_poses):
    with pytest.raises(ValueError, match="refine_max_shared"):
        _run(toy_preprocessed, toy_poses[0], refine_max_shared=1.5)
