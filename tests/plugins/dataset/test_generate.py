"""Dataset generation: the on-disk format, ground truth, determinism, caching by key, resume."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial import cKDTree

from mrg_pipeline.artefacts import GroundTruth, PointCloud, TriangleMesh
from plugins.dataset.loader import sample_mesh_surface
from plugins.dataset.synthetic import generate as gen
from plugins.dataset.synthetic.format import (
    DatasetFormatError, read_index, read_scene_file, scene_path,
)
from plugins.dataset.synthetic.generate import (
    as_dataset_config, dataset_key, generate_dataset, scene_plan, scene_seed, split_sizes, tiny_dataset_config,
)
from plugins.dataset.synthetic.load_scene import DatasetSceneConfig, load_dataset_scene


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """Three coarse test scenes (easy, medium, hard) in a fresh cache: (config, root)."""
    cache = tmp_path_factory.mktemp("cache")
    cfg = tiny_dataset_config()
    return cfg, generate_dataset(cfg, cache_dir=cache)


def test_root_is_keyed_under_the_cache(tiny):
    cfg, root = tiny
    assert root.name == dataset_key(cfg) and root.parent.name == "dataset"


def test_index_lists_every_scene_with_tier_count_and_seed(tiny):
    cfg, root = tiny
    index = read_index(root)
    assert index["key"] == dataset_key(cfg)
    assert [r["scene_id"] for r in index["scenes"]] == ["test_00000", "test_00001", "test_00002"]
    assert [r["tier"] for r in index["scenes"]] == ["easy", "medium", "hard"]
    assert index["splits"] == {"train": [], "val": [], "test": ["test_00000", "test_00001", "test_00002"]}
    assert index["tiers"] == {"easy": ["test_00000"], "medium": ["test_00001"], "hard": ["test_00002"]}
    for record in index["scenes"]:
        tier = cfg.tiers[record["tier"]]
        assert tier.min_instances <= record["n_instances"] <= tier.max_instances
        assert record["seed"] == scene_seed(cfg.seed, "test", record["index"], record["tier"])
        assert len(record["visible_fraction"]) == record["n_instances"]
        assert (root / record["file"]).is_file()


def test_scene_file_holds_typed_artefacts(tiny):
    _, root = tiny
    for record in read_index(root)["scenes"]:
        art = read_scene_file(root / record["file"])
        scene, model, truth = art["scene"], art["model"], art["ground_truth"]
        assert isinstance(scene, PointCloud) and isinstance(model, TriangleMesh) and isinstance(truth, GroundTruth)
        assert len(scene) == record["n_points"] and scene.labels is not None
        assert truth.transforms.shape == (record["n_instances"], 4, 4)
        np.testing.assert_allclose(truth.visible_fraction, record["visible_fraction"], atol=1e-4)
        assert set(np.unique(scene.labels)) <= {-2, -1, *range(record["n_instances"])}
        assert model.name == "ur5" and len(model.faces) > 0
        assert art["stations"].points.shape == (record["n_stations"], 3)


def test_labelled_points_lie_on_the_model_at_its_pose(tiny):
    _, root = tiny
    art = read_scene_file(root / "test" / "test_00002.mcap")
    scene, model, truth = art["scene"], art["model"], art["ground_truth"]
    surface = sample_mesh_surface(model.vertices, model.faces, 60_000)
    for j, transform in enumerate(truth.transforms):
        points = scene.world_points()[scene.labels == j]
        assert len(points) > 20
        placed = surface @ transform[:3, :3].T + transform[:3, 3]
        distance, _ = cKDTree(placed).query(points)
        # range noise of a few mm plus the surface sampling's spacing
        assert np.percentile(distance, 95) < 0.02, (j, np.percentile(distance, 95))


def test_same_config_same_scenes_and_prefix_independent_of_size(tiny, tmp_path):
    cfg, root = tiny
    # Fewer scenes into another root: each scene is a function of its index, not of the split size.
    other = generate_dataset(replace(cfg, n_scenes=2), root=tmp_path / "again")
    assert [r["scene_id"] for r in read_index(other)["scenes"]] == ["test_00000", "test_00001"]
    for name in ("test_00000", "test_00001"):
        a, b = read_scene_file(scene_path(root, "test", name)), read_scene_file(scene_path(other, "test", name))
        assert np.array_equal(a["scene"].points, b["scene"].points)
        assert np.array_equal(a["scene"].labels, b["scene"].labels)
        assert np.array_equal(a["ground_truth"].transforms, b["ground_truth"].transforms)


def test_rerun_reuses_and_resumes_without_generating(tiny, tmp_path, monkeypatch):
    cfg, root = tiny
    calls = []
    monkeypatch.setattr(gen, "make_scene", lambda *a: calls.append(a) or pytest.fail("regenerated a cached scene"))
    before = {p.name: p.stat().st_mtime_ns for p in (root / "test").iterdir()}
    assert generate_dataset(replace(cfg, workers=2, progress=True), cache_dir=root.parent.parent) == root
    # A killed run leaves scene files without index.json: they carry their own records.
    (root / "index.json").unlink()
    generate_dataset(cfg, cache_dir=root.parent.parent)
    assert not calls
    assert {p.name: p.stat().st_mtime_ns for p in (root / "test").iterdir()} == before
    assert len(read_index(root)["scenes"]) == 3


def test_key_changes_with_what_defines_scenes_only():
    cfg = tiny_dataset_config()
    key = dataset_key(cfg)
    assert dataset_key(replace(cfg, seed=1)) != key
    assert dataset_key(replace(cfg, scanner=replace(cfg.scanner, angular_step_deg=0.5))) != key
    assert dataset_key(replace(cfg, tier_cycle=["hard"])) != key
    # how many / which splits / how: not in the key (scenes do not depend on them)
    assert dataset_key(replace(cfg, n_scenes=50, workers=2, splits=["train", "test"], progress=True)) == key


def test_split_sizes_and_tier_cycle():
    cfg = as_dataset_config({"n_scenes": 100})
    assert split_sizes(cfg) == {"train": 70, "val": 10, "test": 20}
    assert sum(split_sizes(replace(cfg, n_scenes=7)).values()) == 7
    plans = scene_plan(cfg, ["test"])
    assert [p.tier for p in plans[:6]] == ["easy", "medium", "hard"] * 2
    assert len({p.seed for p in scene_plan(cfg)}) == 100  # every scene its own seed, across splits


def test_config_errors_name_the_field():
    with pytest.raises(ValueError, match="tier_cycle names tier 'extreme'"):
        generate_dataset(replace(tiny_dataset_config(), tier_cycle=["extreme"]), cache_dir="/nonexistent")
    with pytest.raises(ValueError, match="tiers.easy: need 1 <= min_instances"):
        cfg = tiny_dataset_config()
        generate_dataset(replace(cfg, tiers={"easy": replace(cfg.tiers["easy"], min_instances=3, max_instances=2)},
                                 tier_cycle=["easy"]), cache_dir="/nonexistent")
    with pytest.raises(Exception, match="n_scene"):
        as_dataset_config({"n_scene": 3})  # typo: OmegaConf names the key


def test_load_dataset_scene_stage(tiny):
    _, root = tiny
    path = scene_path(root, "test", "test_00001")
    out = load_dataset_scene(DatasetSceneConfig(root=str(root), scene_id="test_00001", scene_file=str(path)))
    assert set(out) == {"scene", "model", "ground_truth"} and len(out["ground_truth"]) == 2
    with pytest.raises(ValueError, match="scene_file is empty"):
        load_dataset_scene(DatasetSceneConfig(root=str(root), scene_id="test_00001"))
    with pytest.raises(DatasetFormatError, match="does not exist"):
        load_dataset_scene(DatasetSceneConfig(scene_file=str(root / "test" / "test_00099.mcap")))


def test_index_json_is_strict_json(tiny):
    _, root = tiny
    json.loads((root / "index.json").read_text(), parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}"))


def test_a_corrupt_scene_file_is_a_named_error(tiny, tmp_path):
    _, root = tiny
    broken = tmp_path / "test_00000.mcap"
    data = (root / "test" / "test_00000.mcap").read_bytes()
    broken.write_bytes(data[:1000] + bytes(200) + data[1200:])
    with pytest.raises(DatasetFormatError, match="generate the dataset again"):
        read_scene_file(broken)


def test_input_dataset_scene_derives_the_file_and_keys_by_content(tiny, compose_config, tmp_path):
    from mrg_pipeline.dag import build_pipeline
    from mrg_pipeline.runner import compute_keys

    _, root = tiny
    cfg = compose_config(["input=dataset_scene", f"input.root={root}", "input.scene_id=test_00001"])
    pipeline = build_pipeline(cfg)
    node = pipeline.nodes["input"]
    assert node.spec.name == "load_dataset_scene"
    assert node.config.scene_file == str(root / "test" / "test_00001.mcap")
    # The key hashes the file's content, not its path: a copied root keeps every cached result.
    copy = tmp_path / "copy"
    (copy / "test").mkdir(parents=True)
    (copy / "test" / "test_00001.mcap").write_bytes((root / "test" / "test_00001.mcap").read_bytes())
    moved = build_pipeline(compose_config(["input=dataset_scene", f"input.root={copy}", "input.scene_id=test_00001"]))
    assert compute_keys(moved)["input"] == compute_keys(pipeline)["input"]
    other = build_pipeline(compose_config(["input=dataset_scene", f"input.root={root}", "input.scene_id=test_00002"]))
    assert compute_keys(other)["input"] != compute_keys(pipeline)["input"]
