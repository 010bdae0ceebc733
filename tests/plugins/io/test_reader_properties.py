"""Property tests (hypothesis) of the scan and model readers on generated files."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import trimesh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from plugins.io.readers import read_model, read_scene

coordinates = st.floats(-1e4, 1e4, allow_nan=False, allow_infinity=False, width=32)
clouds = arrays(np.float64, st.tuples(st.integers(1, 300), st.just(3)), elements=coordinates)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(clouds, st.sampled_from([".ply", ".pcd", ".xyz", ".txt"]))
def test_written_clouds_read_back(tmp_path, points, suffix):
    path = tmp_path / f"cloud{suffix}"
    if suffix in (".ply", ".pcd"):
        o3d.io.write_point_cloud(str(path), o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points)))
    else:
        path.write_text("\n".join(" ".join(repr(float(v)) for v in row) for row in points))
    loaded = read_scene(str(path))
    np.testing.assert_allclose(loaded.points, points, rtol=1e-6, atol=1e-6)


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.floats(0.05, 5.0), st.floats(0.05, 5.0), st.floats(0.05, 5.0), st.sampled_from([".stl", ".obj", ".ply"]))
def test_written_meshes_read_back(tmp_path, x, y, z, suffix):
    mesh = trimesh.creation.box(extents=(x, y, z))
    path = tmp_path / f"mesh{suffix}"
    mesh.export(path)
    loaded = read_model(str(path))
    np.testing.assert_allclose(np.ptp(loaded.vertices, axis=0), [x, y, z], rtol=1e-5)
    assert len(loaded.faces) == 12
