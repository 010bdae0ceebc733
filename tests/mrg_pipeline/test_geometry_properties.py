"""Property tests (hypothesis) of the geometric core."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from mrg_pipeline.geometry import (
    invert_transform, kabsch, local_to_world, make_transform, pairwise_add, quaternion_to_rotation,
    rotation_error_deg, rotation_to_euler_xyz_deg, rotation_to_quaternion, transform_points, translation_error,
    world_to_local,
)

finite = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)
quaternions = arrays(np.float64, 4, elements=st.floats(-1, 1, allow_nan=False)).filter(
    lambda q: np.linalg.norm(q) > 0.1)
translations = arrays(np.float64, 3, elements=finite)
clouds = arrays(np.float64, st.tuples(st.integers(4, 40), st.just(3)), elements=st.floats(-5, 5, allow_nan=False))


def _transform(quaternion, translation):
    return make_transform(quaternion_to_rotation(quaternion), translation)


@settings(max_examples=60, deadline=None)
@given(quaternions, translations, clouds)
def test_kabsch_recovers_any_rigid_motion(quaternion, translation, points):
    spread = np.linalg.svd(points - points.mean(0), compute_uv=False)
    if spread[1] < 1e-2:  # collinear points do not determine a rotation
        return
    transform = _transform(quaternion, translation)
    recovered = kabsch(points, transform_points(transform, points))
    np.testing.assert_allclose(transform_points(recovered, points), transform_points(transform, points), atol=1e-6)
    assert np.linalg.det(recovered[:3, :3]) > 0


@settings(max_examples=60, deadline=None)
@given(quaternions, translations, quaternions, translations)
def test_composition_and_inversion(q1, t1, q2, t2):
    a, b = _transform(q1, t1), _transform(q2, t2)
    np.testing.assert_allclose(invert_transform(a) @ a, np.eye(4), atol=1e-9)
    np.testing.assert_allclose(invert_transform(a @ b), invert_transform(b) @ invert_transform(a), atol=1e-6)


@settings(max_examples=60, deadline=None)
@given(quaternions, quaternions, translations, translations)
def test_pose_errors_are_metrics(q1, q2, t1, t2):
    r1, r2 = quaternion_to_rotation(q1), quaternion_to_rotation(q2)
    assert abs(rotation_error_deg(r1, r1)) < 1e-5
    np.testing.assert_allclose(rotation_error_deg(r1, r2), rotation_error_deg(r2, r1), atol=1e-6)
    assert 0.0 <= rotation_error_deg(r1, r2) <= 180.0
    np.testing.assert_allclose(translation_error(t1, t2), np.linalg.norm(t1 - t2))
    # both errors are invariant to a common change of the world frame
    world = _transform(q2, t2)
    a, b = world @ _transform(q1, t1), world @ _transform(q1, t2)
    np.testing.assert_allclose(rotation_error_deg(a[:3, :3], b[:3, :3]), 0.0, atol=1e-4)


@settings(max_examples=40, deadline=None)
@given(quaternions, translations, clouds)
def test_add_is_zero_for_equal_poses_and_the_offset_for_a_translation(quaternion, translation, points):
    transform = _transform(quaternion, translation)
    shifted = transform.copy()
    shifted[:3, 3] += [0.3, 0.0, 0.4]
    add = pairwise_add(transform[None], np.stack([transform, shifted]), points)
    np.testing.assert_allclose(add[0], [0.0, 0.5], atol=1e-9)


@settings(max_examples=60, deadline=None)
@given(quaternions)
def test_quaternion_and_euler_roundtrips(quaternion):
    rotation = quaternion_to_rotation(quaternion)
    np.testing.assert_allclose(quaternion_to_rotation(rotation_to_quaternion(rotation)), rotation, atol=1e-9)
    roll, pitch, yaw = np.radians(rotation_to_euler_xyz_deg(rotation))
    rz = make_transform(quaternion_to_rotation([0, 0, np.sin(yaw / 2), np.cos(yaw / 2)]), np.zeros(3))[:3, :3]
    ry = quaternion_to_rotation([0, np.sin(pitch / 2), 0, np.cos(pitch / 2)])
    rx = quaternion_to_rotation([np.sin(roll / 2), 0, 0, np.cos(roll / 2)])
    np.testing.assert_allclose(rz @ ry @ rx, rotation, atol=1e-6)


@settings(max_examples=40, deadline=None)
@given(quaternions, translations, translations, translations)
def test_local_world_frames_roundtrip(quaternion, translation, source_origin, target_origin):
    transform = _transform(quaternion, translation)
    world = local_to_world(transform, source_origin * 1e3, target_origin * 1e3)
    np.testing.assert_allclose(world_to_local(world, source_origin * 1e3, target_origin * 1e3), transform, atol=1e-6)
