"""Faults: a run killed mid-stage, concurrent writers, a full disk, reproducibility."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from mrg_pipeline.cache import Cache
from mrg_pipeline.codecs import read_artefacts
from mrg_pipeline.dag import build_pipeline
from mrg_pipeline.runner import run_pipeline

HERE = Path(__file__).resolve().parent

SCRIPT = textwrap.dedent('''
    import json, sys
    sys.path.insert(0, sys.argv[4])
    from mrg_pipeline.cache import Cache
    from mrg_pipeline.dag import build_pipeline
    from mrg_pipeline.registry import Registry
    from mrg_pipeline.runner import run_pipeline
    from slow_stages import register

    registry = Registry()
    register(registry, count=200000)
    cache_dir, pause, marker = sys.argv[1], float(sys.argv[2]), sys.argv[3]
    config = {"make": {"stage": "make"},
              "slow": {"stage": "slow", "inputs": {"cloud": "make.cloud"}, "pause": pause, "marker": marker}}
    result = run_pipeline(build_pipeline(config, registry), Cache(cache_dir), progress=False)
    print(json.dumps({n: r.status for n, r in result.records.items()}))
''')


def _start(tmp_path, pause, marker=""):
    script = tmp_path / "run.py"
    script.write_text(SCRIPT)
    return subprocess.Popen([sys.executable, str(script), str(tmp_path / "cache"), str(pause), marker, str(HERE)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_sigkill_mid_stage_then_rerun(tmp_path):
    marker = tmp_path / "started"
    process = _start(tmp_path, pause=60.0, marker=str(marker))
    deadline = time.time() + 60
    while not marker.exists() and time.time() < deadline:
        time.sleep(0.05)
    assert marker.exists(), process.stderr.read() if process.poll() is not None else "stage never started"
    os.kill(process.pid, signal.SIGKILL)
    process.wait()
    # The finished stage is cached and valid; the killed one left no entry.
    make_entries = list((tmp_path / "cache" / "make").glob("*.mcap"))
    assert len(make_entries) == 1 and read_artefacts(make_entries[0])["cloud"].points.shape == (200000, 3)
    assert not list((tmp_path / "cache" / "slow").glob("*.mcap"))
    # What a writer killed in the middle of writing leaves: a temporary beside the entry.
    key = next((tmp_path / "cache" / "slow").glob("*.lock")).stem
    (tmp_path / "cache" / "slow" / f".{key}.mcap.x1y2.tmp").write_bytes(b"\x89MCAP0\r\n partial")

    rerun = _start(tmp_path, pause=0.0)
    out, err = rerun.communicate(timeout=120)
    assert rerun.returncode == 0, err
    assert json.loads(out.strip().splitlines()[-1]) == {"make": "cached", "slow": "ran"}
    leftovers = [p.name for p in (tmp_path / "cache").rglob("*.tmp")]
    assert leftovers == []


def test_two_processes_computing_the_same_key(tmp_path):
    first, second = _start(tmp_path, pause=1.0), _start(tmp_path, pause=1.0)
    outputs = [p.communicate(timeout=120) for p in (first, second)]
    assert first.returncode == 0 and second.returncode == 0, outputs
    statuses = [json.loads(out.strip().splitlines()[-1]) for out, _ in outputs]
    # the per-key lock makes the later process reuse the earlier one's result
    assert sorted(s["slow"] for s in statuses) == ["cached", "ran"]
    entries = list((tmp_path / "cache" / "slow").glob("*.mcap"))
    assert len(entries) == 1
    np.testing.assert_array_equal(read_artefacts(entries[0])["cloud"].points.shape, (200000, 3))


def test_full_disk_is_a_clear_error_and_leaves_no_entry(toy, tmp_path, monkeypatch):
    import errno

    from mrg_pipeline import codecs
    from mrg_pipeline.cache import CacheWriteError

    def no_space(stream, artefacts, metadata):
        stream.write(b"\x89MCAP0\r\n" + b"\x00" * 1000)
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr("mrg_pipeline.cache.write_artefacts", no_space)
    with pytest.raises(CacheWriteError, match="no space left to write"):
        run_pipeline(build_pipeline(toy.chain(), toy.registry), Cache(tmp_path / "cache"), progress=False)
    assert [p for p in (tmp_path / "cache").rglob("*") if p.is_file() and not p.name.endswith(".lock")] == []
    assert codecs.write_artefacts is not no_space  # only the cache's reference was patched


def test_same_config_twice_gives_identical_outputs(toy, tmp_path):
    first = run_pipeline(build_pipeline(toy.chain(), toy.registry), Cache(tmp_path / "a"), progress=False)
    second = run_pipeline(build_pipeline(toy.chain(), toy.registry), Cache(tmp_path / "b"), progress=False)
    assert first.keys == second.keys
    a = read_artefacts(next((tmp_path / "a" / "toy_pose").glob("*.mcap")))["registrations"]
    b = read_artefacts(next((tmp_path / "b" / "toy_pose").glob("*.mcap")))["registrations"]
    np.testing.assert_array_equal(a.transforms, b.transforms)
    np.testing.assert_array_equal(a.scores, b.scores)
