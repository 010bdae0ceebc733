import errno
import multiprocessing
import os

import numpy as np
import pytest

from mrg_pipeline.artefacts import PointCloud
from mrg_pipeline.cache import Cache, CacheWriteError, stage_key, write_atomic
from mrg_pipeline.codecs import read_artefacts


def _key(**changes):
    base = dict(name="s", version="1", code_hash="c", config={"a": 1}, input_keys={"x": "k:p"}, file_hashes={})
    base.update(changes)
    return stage_key(base["name"], base["version"], base["code_hash"], base["config"], base["input_keys"],
                     base["file_hashes"])


def test_key_changes_with_every_ingredient():
    reference = _key()
    assert _key() == reference
    variants = [_key(name="t"), _key(version="2"), _key(code_hash="d"), _key(config={"a": 2}),
                _key(input_keys={"x": "other:p"}), _key(file_hashes={"scene": "h"})]
    assert len({reference, *variants}) == 1 + len(variants)
    # canonical JSON: key order of the config does not matter
    assert _key(config={"a": 1, "b": 2}) == _key(config={"b": 2, "a": 1})


def test_store_load_and_corruption_recovery(tmp_path, caplog):
    cache = Cache(tmp_path)
    outputs = {"cloud": PointCloud(np.ones((4, 3)))}
    path = cache.store("stage", "k1", outputs, {"stage": "stage"})
    assert path == tmp_path / "stage" / "k1.mcap" and cache.has("stage", "k1")
    assert cache.load("stage", "k1", {"cloud": PointCloud})["cloud"].points.shape == (4, 3)
    path.write_bytes(path.read_bytes()[:-30])
    assert not cache.has("stage", "k1")
    assert cache.load("stage", "k1", {"cloud": PointCloud}) is None
    assert "corrupt" in caplog.text and not path.exists()


def test_disabled_and_refresh(tmp_path):
    outputs = {"cloud": PointCloud(np.ones((4, 3)))}
    assert Cache(tmp_path, enabled=False).store("s", "k", outputs, {}) is None
    assert not (tmp_path / "s").exists()
    Cache(tmp_path).store("s", "k", outputs, {})
    assert Cache(tmp_path, refresh=True).load("s", "k", {"cloud": PointCloud}) is None


def test_failed_write_leaves_nothing(tmp_path):
    target = tmp_path / "s" / "k.mcap"

    def fail(stream):
        stream.write(b"partial")
        raise OSError(errno.ENOSPC, "No space left on device")

    with pytest.raises(CacheWriteError, match="no space left to write .*k.mcap"):
        write_atomic(target, fail)
    assert list((tmp_path / "s").iterdir()) == []


def _writer(arguments):
    directory, seed = arguments
    cache = Cache(directory)
    cloud = PointCloud(np.full((20000, 3), seed, dtype=np.float32))
    for _ in range(5):
        cache.store("race", "same", {"cloud": cloud}, {"stage": "race"})
    return os.getpid()


def test_concurrent_writers_of_one_key_leave_one_valid_entry(tmp_path):
    with multiprocessing.get_context("spawn").Pool(2) as pool:
        pool.map(_writer, [(tmp_path, 1.0), (tmp_path, 1.0), (tmp_path, 1.0), (tmp_path, 1.0)])
    files = sorted(p.name for p in (tmp_path / "race").iterdir())
    assert files == ["same.mcap"]
    loaded = read_artefacts(tmp_path / "race" / "same.mcap", {"cloud": PointCloud})
    assert loaded["cloud"].points.shape == (20000, 3)


def test_memoised_computes_once_per_key_and_keeps_it_in_the_active_cache(tmp_path):
    from mrg_pipeline.cache import active_cache, clear_memo, memo_key, memoised

    calls = []

    def compute():
        calls.append(1)
        return {"a": np.arange(5, dtype=np.float64) / 3, "b": np.zeros((0, 3), np.int64)}

    key = memo_key("v1", np.arange(3).tobytes())
    assert memo_key("ab", "c") != memo_key("a", "bc")
    clear_memo()
    with active_cache(Cache(tmp_path)):
        first = memoised("thing", key, compute)
        first["a"][0] = 99.0  # a copy: the memo keeps its own
        again = memoised("thing", key, compute)
    assert len(calls) == 1 and again["a"][0] == 0.0 and again["b"].dtype == np.int64
    assert (tmp_path / "memo" / "thing" / f"{key}.npz").is_file()
    clear_memo()  # a new process: read back from disk, exact
    with active_cache(Cache(tmp_path)):
        stored = memoised("thing", key, compute)
    assert len(calls) == 1 and stored["a"].tobytes() == (np.arange(5, dtype=np.float64) / 3).tobytes()
    clear_memo()
    with active_cache(Cache(tmp_path, refresh=True)):
        memoised("thing", key, compute)
    assert len(calls) == 2


def test_memoised_writes_nothing_with_the_cache_off_and_recomputes_a_broken_entry(tmp_path, caplog):
    from mrg_pipeline.cache import active_cache, clear_memo, memoised

    calls = []

    def compute():
        calls.append(1)
        return {"a": np.ones(2)}

    clear_memo()
    with active_cache(Cache(tmp_path, enabled=False)):
        memoised("thing", "k", compute)
    assert not (tmp_path / "memo").exists()
    clear_memo()
    (tmp_path / "memo" / "thing").mkdir(parents=True)
    (tmp_path / "memo" / "thing" / "k.npz").write_bytes(b"not a zip")
    with active_cache(Cache(tmp_path)):
        assert memoised("thing", "k", compute)["a"].tolist() == [1.0, 1.0]
    assert len(calls) == 2 and "unreadable" in caplog.text
    clear_memo()
