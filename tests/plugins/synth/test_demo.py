"""The demo scene is deterministic, consistent, and usable as a Hydra structured config."""

from dataclasses import replace

import numpy as np
import pytest

from plugins.synth.cell import CellConfig
from plugins.synth.demo import DemoConfig, DemoScene, make_demo_scene
from plugins.synth.scanner import ScannerConfig

FIELDS = ("scene_points", "scene_labels", "model_vertices", "model_faces", "gt_poses", "visible_fraction")


def small(seed=0, **kw):
    """A coarse demo that builds in about a second."""
    return DemoConfig(
        robot=kw.pop("robot", "ur5"),
        n_instances=kw.pop("n_instances", 2),
        seed=seed,
        cell=CellConfig(floor_x_m=8.0, floor_y_m=6.0, n_welding_tables=2, n_cabinets=1, n_pallets=1),
        scanner=ScannerConfig(n_stations=2, angular_step_deg=0.5, visibility_samples=4000),
        **kw,
    )


@pytest.fixture(scope="module")
def scene():
    return make_demo_scene(small())


def test_scene_contract(scene):
    assert isinstance(scene, DemoScene)
    n = len(scene.scene_points)
    assert scene.scene_points.dtype == np.float32 and scene.scene_points.shape == (n, 3)
    assert scene.scene_labels.dtype == np.int32 and scene.scene_labels.shape == (n,)
    assert scene.model_vertices.dtype == np.float64 and scene.model_faces.dtype == np.int64
    assert scene.gt_poses.shape == (2, 4, 4) and scene.gt_poses.dtype == np.float64
    assert np.allclose(scene.gt_poses[:, 3], [0, 0, 0, 1])
    assert scene.visible_fraction.shape == (2,)
    assert np.all((scene.visible_fraction > 0) & (scene.visible_fraction < 1))
    assert scene.robot_name == "ur5"
    labels = set(np.unique(scene.scene_labels))
    assert {-2, -1, 0, 1} <= labels <= {-2, -1, 0, 1}


def test_labelled_points_sit_on_their_gt_pose(scene):
    # coarse check through the model's frame: points of instance j mapped back
    # by T_j^-1 fall inside the model's bounding box
    lo, hi = scene.model_vertices.min(0) - 0.03, scene.model_vertices.max(0) + 0.03
    for j, T in enumerate(scene.gt_poses):
        p = scene.scene_points[scene.scene_labels == j].astype(np.float64)
        local = (p - T[:3, 3]) @ T[:3, :3]
        assert np.all((local >= lo) & (local <= hi))


def test_same_seed_same_scene(scene):
    again = make_demo_scene(small())
    for f in FIELDS:
        assert np.array_equal(getattr(scene, f), getattr(again, f)), f


def test_other_seed_other_scene(scene):
    other = make_demo_scene(small(seed=1))
    assert not np.allclose(other.gt_poses, scene.gt_poses)
    assert len(other.scene_points) != len(scene.scene_points) or not np.array_equal(
        other.scene_points, scene.scene_points
    )


def test_hydra_structured_config():
    from omegaconf import OmegaConf

    base = OmegaConf.structured(DemoConfig)
    merged = OmegaConf.merge(base, OmegaConf.from_dotlist(["robot=panda", "scanner.n_stations=2", "cell.floor_x_m=9"]))
    obj = OmegaConf.to_object(merged)
    assert isinstance(obj, DemoConfig) and isinstance(obj.scanner, ScannerConfig)
    assert obj.robot == "panda" and obj.scanner.n_stations == 2 and obj.cell.floor_x_m == 9.0
    # a DictConfig (Hydra passes those around) is accepted as well as the dataclass
    cfg = OmegaConf.structured(small())
    a = make_demo_scene(cfg)
    b = make_demo_scene(small())
    assert np.array_equal(a.scene_points, b.scene_points)


def test_no_distractors_and_unknown_robot():
    s = make_demo_scene(replace(small(), n_distractors=0))
    assert not np.any(s.scene_labels == -2)
    with pytest.raises(ValueError, match="neither a builtin"):
        make_demo_scene(replace(small(), robot="r2d2"))
