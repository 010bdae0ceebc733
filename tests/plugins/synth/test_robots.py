"""Robot CAD models load from installed packages, posed and plausibly sized."""

import numpy as np
import pytest

from plugins.synth.robots import (
    BUILTIN_ROBOTS,
    RobotSpec,
    available_robots,
    data_root,
    load_robot,
    resolve_urdf,
    robot_mesh,
)

# (min, max) height in metres of each builtin in its working configuration
HEIGHTS = {
    "ur10": (1.0, 2.0),
    "ur5": (0.5, 1.2),
    "xarm7": (0.4, 1.0),
    "panda": (0.5, 1.2),
    "kuka_iiwa": (0.6, 1.3),
}


def test_required_builtins_are_installed():
    names = available_robots()
    for name in ("ur10", "ur5", "xarm7", "panda"):
        assert name in names, f"{name}: {resolve_urdf(BUILTIN_ROBOTS[name])} missing"
    assert (data_root("example-robot-data") / "example-robot-data" / "robots").is_dir()


@pytest.mark.parametrize("name", sorted(BUILTIN_ROBOTS))
def test_builtin_mesh_is_a_plausible_robot(name):
    if name not in available_robots():
        pytest.skip(f"{name} data not installed")
    v, f = robot_mesh(BUILTIN_ROBOTS[name])
    assert v.dtype == np.float64 and v.ndim == 2 and v.shape[1] == 3
    assert f.dtype == np.int64 and f.ndim == 2 and f.shape[1] == 3
    assert 1000 < len(f) <= 200_000
    assert f.min() >= 0 and f.max() < len(v)
    assert np.isfinite(v).all()
    lo, hi = HEIGHTS[name]
    height = v[:, 2].max()
    assert lo < height < hi, f"{name} is {height:.2f} m tall"
    # standing on its base: nothing sinks into the floor, base near the origin
    assert v[:, 2].min() > -0.01
    base = v[v[:, 2] < 0.02]
    assert np.linalg.norm(base[:, :2].mean(axis=0)) < 0.1
    reach = np.linalg.norm(v[:, :2], axis=1).max()
    assert 0.2 < reach < 1.5


def test_mesh_is_cached_and_read_only():
    spec = BUILTIN_ROBOTS["ur5"]
    a, fa = robot_mesh(spec)
    b, _ = robot_mesh(spec)
    assert a is b
    with pytest.raises(ValueError):
        a[0, 0] = 1.0  # shared through the cache: must not be mutable
    assert not fa.flags.writeable


def test_joint_configuration_is_applied():
    straight = load_robot("ur5", joints={n: 0.0 for n, _ in BUILTIN_ROBOTS["ur5"].joints})
    working = load_robot("ur5")
    # all-zeros UR arm lies horizontal; the working pose rises
    assert straight[0][:, 2].max() < 0.3
    assert working[0][:, 2].max() > 0.5


def test_missing_urdf_names_the_path(tmp_path):
    path = tmp_path / "nope.urdf"
    with pytest.raises(ValueError, match="nope.urdf"):
        robot_mesh(RobotSpec("nope", str(path)))
    with pytest.raises(ValueError, match="neither a builtin"):
        load_robot("not_a_robot")


def test_unknown_joint_is_rejected():
    spec = BUILTIN_ROBOTS["ur5"]
    bad = RobotSpec(spec.name, spec.urdf, spec.package, (("no_such_joint", 1.0),))
    with pytest.raises(ValueError, match="no_such_joint"):
        robot_mesh(bad)


def _write_urdf(folder, with_mesh: bool):
    import trimesh

    mesh_xml = ""
    if with_mesh:
        trimesh.creation.box(extents=(0.2, 0.2, 0.5)).export(folder / "link.stl")
        mesh_xml = (
            '<visual><origin xyz="0 0 0.25"/>'
            '<geometry><mesh filename="link.stl"/></geometry></visual>'
        )
    urdf = folder / ("robot.urdf" if with_mesh else "empty.urdf")
    urdf.write_text(
        f"""<?xml version="1.0"?>
<robot name="r">
  <link name="base">{mesh_xml}</link>
  <link name="arm">{mesh_xml}</link>
  <joint name="j1" type="revolute">
    <parent link="base"/><child link="arm"/><origin xyz="0 0 0.5"/>
    <axis xyz="0 1 0"/><limit lower="-3" upper="3" effort="1" velocity="1"/>
  </joint>
</robot>
"""
    )
    return urdf


def test_user_urdf_relative_meshes_and_fk(tmp_path):
    urdf = _write_urdf(tmp_path, with_mesh=True)
    v, f = load_robot(str(urdf))
    assert np.isclose(v[:, 2].max(), 1.0, atol=1e-6)  # two stacked 0.5 m boxes
    v, _ = load_robot(str(urdf), joints={"j1": np.pi / 2})
    # second box rotated to horizontal about y at z = 0.5
    assert np.isclose(v[:, 2].max(), 0.6, atol=1e-6)
    assert np.isclose(v[:, 0].max(), 0.5, atol=1e-6)


def test_user_urdf_without_meshes(tmp_path):
    urdf = _write_urdf(tmp_path, with_mesh=False)
    with pytest.raises(ValueError, match="no visual or collision meshes"):
        load_robot(str(urdf))


def test_plain_mesh_robot(tmp_path):
    import trimesh

    from plugins.synth.robots import load_robot

    trimesh.creation.box(extents=(0.3, 0.3, 1.0)).export(tmp_path / "robot.stl")
    vertices, faces = load_robot(str(tmp_path / "robot.stl"))
    assert len(faces) == 12 and np.allclose(np.ptp(vertices, axis=0), [0.3, 0.3, 1.0])
    with pytest.raises(ValueError, match="no joints"):
        load_robot(str(tmp_path / "robot.stl"), {"elbow": 1.0})
