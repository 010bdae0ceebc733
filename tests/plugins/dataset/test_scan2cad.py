"""The Scan2CAD adapter on a tiny sample written in PointCLM's layout (layout.py documents it)."""

from __future__ import annotations

import numpy as np
import pytest

from mrg_pipeline.artefacts import Correspondences, GroundTruth, PointCloud, TriangleMesh
from plugins.dataset.scan2cad.layout import (
    Scan2CadLayoutError, instance_count, pair_file, pair_index_from_name, read_pair, split_range,
)
from plugins.dataset.scan2cad.load_pair import Scan2CadPairConfig, load_scan2cad_pair


def _rotation_z(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def write_sample(root, n_pairs=3, n_corr=50, seed=0):
    """PointCLM-style files: dataNNNNN.npz (scan, shape, trans [, features]) and the
    (P, C, 2) [shape, scan] correspondence table. Returns the per-pair (trans, shape, scan)."""
    rng = np.random.default_rng(seed)
    pairs, table = [], []
    for i in range(n_pairs):
        shape = rng.random((300, 3)) * [0.5, 0.4, 0.8]                 # a chair-sized CAD sample
        k = 2 + i                                                      # 2, 3, 4 instances
        trans = np.tile(np.eye(4), (k, 1, 1))
        for j in range(k):
            trans[j, :3, :3] = _rotation_z(rng.uniform(0, 2 * np.pi))
            trans[j, :3, 3] = [1.5 * j, rng.uniform(0, 3), 0.0]
        background = np.c_[rng.uniform(-1, 6, (2000, 2)), np.zeros(2000)]  # floor
        instances = [shape @ t[:3, :3].T + t[:3, 3] for t in trans]
        scan = np.concatenate([background, *instances])
        extra = {"scan_ft": rng.random((len(scan), 32), dtype=np.float32),
                 "shape_ft": rng.random((len(shape), 32), dtype=np.float32)} if i == 1 else {}
        np.savez(pair_file(root, i), scan=scan, shape=shape, trans=trans, **extra)
        # correct matches into the first instance, as make_correspondence.py's top-k would give
        source = rng.integers(0, len(shape), n_corr)
        table.append(np.c_[source, 2000 + source])
        pairs.append((trans, shape, scan))
    np.save(root / "correspondence_topk_score_5cm.npy", np.array(table))
    return pairs


@pytest.fixture
def sample(tmp_path):
    return tmp_path, write_sample(tmp_path)


def test_reads_scene_model_truth_and_correspondences(sample):
    root, pairs = sample
    for i, (trans, shape, scan) in enumerate(pairs):
        out = load_scan2cad_pair(Scan2CadPairConfig(
            pair_file=str(pair_file(root, i)), correspondences_file=str(root / "correspondence_topk_score_5cm.npy")))
        assert isinstance(out["scene"], PointCloud) and isinstance(out["model"], TriangleMesh)
        assert isinstance(out["ground_truth"], GroundTruth) and isinstance(out["correspondences"], Correspondences)
        np.testing.assert_allclose(out["scene"].points, scan, atol=1e-6)
        np.testing.assert_allclose(out["model"].vertices, shape, atol=1e-6)
        assert len(out["model"].faces) == 0 and out["model"].name == "cad"
        np.testing.assert_array_equal(out["ground_truth"].transforms, trans)
        assert out["ground_truth"].known and np.isnan(out["ground_truth"].visible_fraction).all()
        # the correspondences index model_points / scene of this pair and are right under trans[0]
        c = out["correspondences"]
        src = out["model_points"].points[c.model_rows].astype(np.float64)
        tgt = out["scene"].points[c.scene_rows].astype(np.float64)
        np.testing.assert_allclose(src @ trans[0, :3, :3].T + trans[0, :3, 3], tgt, atol=1e-5)


def test_without_correspondences_the_port_is_empty(sample):
    root, _ = sample
    out = load_scan2cad_pair(Scan2CadPairConfig(pair_file=str(pair_file(root, 0))))
    assert len(out["correspondences"]) == 0


def test_indices_beyond_the_pair_are_reported(sample, tmp_path):
    root, _ = sample
    bad = np.full((3, 5, 2), 10_000)
    np.save(tmp_path / "bad.npy", bad)
    with pytest.raises(ValueError, match="feature-extracted"):
        load_scan2cad_pair(Scan2CadPairConfig(pair_file=str(pair_file(root, 0)), correspondences_file=str(tmp_path / "bad.npy")))


def test_pickled_correspondences_are_refused_unless_allowed(sample, tmp_path):
    root, _ = sample
    ragged = np.empty(3, dtype=object)
    for i in range(3):
        ragged[i] = np.zeros((i + 1, 2), np.int64)
    np.save(tmp_path / "ragged.npy", ragged, allow_pickle=True)
    config = Scan2CadPairConfig(pair_file=str(pair_file(root, 2)), correspondences_file=str(tmp_path / "ragged.npy"))
    with pytest.raises(Scan2CadLayoutError, match="allow_pickle"):
        load_scan2cad_pair(config)
    config.allow_pickle = True
    assert len(load_scan2cad_pair(config)["correspondences"]) == 3


def test_layout_helpers(sample, tmp_path):
    root, _ = sample
    assert pair_index_from_name(pair_file(root, 1746)) == 1746
    assert instance_count(pair_file(root, 2)) == 4
    assert split_range("test") == range(1746, 2184)
    assert split_range("val", {"train": 1, "val": 1, "test": 1}) == range(1, 2)
    np.savez(tmp_path / "data00009.npz", points=np.zeros((3, 3)))
    with pytest.raises(Scan2CadLayoutError, match="lacks arrays"):
        read_pair(tmp_path / "data00009.npz")
    with pytest.raises(Scan2CadLayoutError, match="does not exist"):
        read_pair(tmp_path / "data00010.npz")


def test_pipeline_accepts_the_pair_and_pointclm_correspondences(sample, compose_config):
    from mrg_pipeline.dag import build_pipeline

    root, _ = sample
    base = ["input=scan2cad_pair", f"input.pair_file={pair_file(root, 0)}",
            f"input.correspondences_file={root / 'correspondence_topk_score_5cm.npy'}"]
    assert build_pipeline(compose_config(base)).nodes["input"].spec.name == "load_scan2cad_pair"
    # the documented rewiring: the estimator on PointCLM's correspondences instead of FPFH's
    rewired = build_pipeline(compose_config([
        *base, "+experiment=learning_free", "estimator=sequential_ransac",
        "estimator.inputs.correspondences=input.correspondences", "estimator.inputs.model=input.model_points",
        "estimator.inputs.scene=input.scene", "sim.inputs.correspondences=input.correspondences"]))
    assert rewired.nodes["estimator"].wiring["correspondences"] == ("input", "correspondences")
