import numpy as np
import pytest

from mrg_pipeline.cache import Cache
from mrg_pipeline.dag import build_pipeline
from mrg_pipeline.runner import run_pipeline


def _run(toy, tmp_path, config, **kwargs):
    return run_pipeline(build_pipeline(config, toy.registry), Cache(tmp_path / "cache", **kwargs), progress=False)


def test_second_run_is_all_cached_and_equal(toy, tmp_path):
    first = _run(toy, tmp_path, toy.chain())
    assert [r.status for r in first.records.values()] == ["ran", "ran", "ran"]
    toy.calls.clear()
    second = _run(toy, tmp_path, toy.chain())
    assert [r.status for r in second.records.values()] == ["cached", "cached", "cached"]
    assert toy.calls == []
    np.testing.assert_array_equal(first.outputs["pose"]["registrations"].transforms,
                                  second.outputs["pose"]["registrations"].transforms)
    assert first.keys == second.keys
    # a cached leaf does not even read its cached upstream entries
    assert set(second.outputs) == {"pose"}


def test_changing_a_downstream_parameter_reruns_only_downstream(toy, tmp_path):
    _run(toy, tmp_path, toy.chain(scale=1.0))
    toy.calls.clear()
    result = _run(toy, tmp_path, toy.chain(scale=2.0))
    assert {n: r.status for n, r in result.records.items()} == {"make": "cached", "shift": "cached", "pose": "ran"}
    assert toy.calls == ["toy_pose"]


def test_non_key_setting_reuses_the_cache(toy, tmp_path):
    _run(toy, tmp_path, toy.chain())
    config = toy.chain()
    config["make"]["workers"] = 8
    assert all(r.status == "cached" for r in _run(toy, tmp_path, config).records.values())


def test_truncated_entry_is_recomputed(toy, tmp_path, caplog):
    first = _run(toy, tmp_path, toy.chain())
    entry = tmp_path / "cache" / "toy_shift" / f"{first.keys['shift']}.mcap"
    entry.write_bytes(entry.read_bytes()[:40])
    pose_entry = tmp_path / "cache" / "toy_pose" / f"{first.keys['pose']}.mcap"
    pose_entry.unlink()  # so that shift's outputs are needed again
    toy.calls.clear()
    result = _run(toy, tmp_path, toy.chain())
    assert result.records["shift"].status == "ran" and result.records["make"].status == "cached"
    assert toy.calls == ["toy_shift", "toy_pose"]
    assert "corrupt" in caplog.text


def test_cache_disabled_and_refresh(toy, tmp_path):
    _run(toy, tmp_path, toy.chain())
    refreshed = _run(toy, tmp_path, toy.chain(), refresh=True)
    assert all(r.status == "ran" for r in refreshed.records.values())
    disabled = _run(toy, tmp_path / "other", toy.chain(), enabled=False)
    assert all(r.status == "ran" for r in disabled.records.values())
    assert not (tmp_path / "other" / "cache").exists()


def test_manifest_layout(toy, tmp_path):
    manifest = _run(toy, tmp_path, toy.chain()).manifest()
    assert set(manifest) == {"stages", "total_seconds", "cache_dir"}
    assert [s["name"] for s in manifest["stages"]] == ["make", "shift", "pose"]
    for entry in manifest["stages"]:
        assert {"name", "key", "status", "seconds"} <= set(entry) and len(entry["key"]) == 64


def test_requested_unknown_node(toy, tmp_path):
    with pytest.raises(KeyError, match="not in the pipeline"):
        run_pipeline(build_pipeline(toy.chain(), toy.registry), Cache(tmp_path), requested=["nope"], progress=False)


def test_fan_in_stage_gets_its_sources_in_order_and_keys_follow_them(toy, tmp_path):
    config = toy.chain()
    config["pose2"] = {"stage": "toy_pose", "inputs": {"cloud": "shift.cloud"}, "scale": 2.0}
    config["gather"] = {"stage": "toy_gather", "inputs": {"registrations": ["pose.registrations", "pose2.registrations"]}}
    result = _run(toy, tmp_path, config)
    gathered = result.outputs["gather"]["registrations"].transforms
    assert len(gathered) == 2 and gathered[1, 0, 3] == pytest.approx(2 * gathered[0, 0, 3])
    swapped = dict(config, gather={"stage": "toy_gather",
                                   "inputs": {"registrations": ["pose2.registrations", "pose.registrations"]}})
    toy.calls.clear()
    again = _run(toy, tmp_path, swapped)
    assert again.keys["gather"] != result.keys["gather"] and toy.calls == ["toy_gather"]
    np.testing.assert_array_equal(again.outputs["gather"]["registrations"].transforms, gathered[::-1])
