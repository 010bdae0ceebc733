"""Runs a validated pipeline: cache keys first, then only the stages whose results are needed.

Keys are computed for every node before anything runs (they depend only on
configs, code and input files). A node is computed only if a requested node
needs its outputs and they are not cached; a cached node whose consumers are
all cached is not even read. Each stage's time and status go into the manifest.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Iterable

from tqdm.auto import tqdm

from .artefacts import Artefact
from .cache import Cache, active_cache, file_content_hash, stage_key
from .dag import Node, Pipeline

log = logging.getLogger(__name__)


class StageError(RuntimeError):
    """A stage failed; the message names the node and stage."""


class InputFileError(StageError):
    """A file named in the config cannot be read."""


class Interrupted(KeyboardInterrupt):
    """Ctrl-C (SIGINT) while the runner worked on ``node``; the entries already stored stay valid.

    A KeyboardInterrupt, so code that handles Ctrl-C handles this too; the CLI turns it into one line.
    """

    def __init__(self, node: str) -> None:
        super().__init__(node)
        self.node = node


@dataclass
class StageRecord:
    name: str
    stage: str
    key: str
    status: str = "skipped"  # "ran" | "cached" | "skipped" (not needed and not cached)
    seconds: float = 0.0     # wall time in this run (computing, or loading from the cache)
    compute_seconds: float | None = None  # time the stage took when it ran (from the entry if cached)
    # The files its source_files fields name (field -> path): a manifest says which checkpoint,
    # scan or model a run read, also when a config resolved the path (mrg_weights.checkpoint).
    files: dict = field(default_factory=dict)


@dataclass
class RunResult:
    outputs: dict[str, dict[str, Artefact]]
    records: dict[str, StageRecord]
    total_seconds: float
    keys: dict[str, str] = field(default_factory=dict)
    cache_dir: str | None = None

    def manifest(self) -> dict:
        return {
            "cache_dir": self.cache_dir,
            "stages": [
                {"name": r.name, "stage": r.stage, "key": r.key, "status": r.status, "seconds": round(r.seconds, 4),
                 "compute_seconds": None if r.compute_seconds is None else round(r.compute_seconds, 4),
                 **({"files": r.files} if r.files else {})}
                for r in self.records.values()
            ],
            "total_seconds": round(self.total_seconds, 4),
        }


def compute_keys(pipeline: Pipeline) -> dict[str, str]:
    keys: dict[str, str] = {}
    for name, node in pipeline.nodes.items():
        file_hashes = {}
        for field_name in node.spec.source_files:
            path = getattr(node.config, field_name)
            if path in (None, ""):
                file_hashes[field_name] = None
                continue
            try:
                file_hashes[field_name] = file_content_hash(path)
            except OSError as error:
                raise InputFileError(f"{name}.{field_name}: cannot read the file '{path}': "
                                     f"{error.strerror or error}; point {name}.{field_name} at an existing file") from error
        input_keys = {port: ([f"{keys[s]}:{p}" for s, p in source] if isinstance(source, list)
                             else f"{keys[source[0]]}:{source[1]}")
                      for port, source in sorted(node.wiring.items())}
        keys[name] = stage_key(node.spec.name, node.spec.version, node.spec.code_hash, node.key_config(),
                               input_keys, file_hashes)
    return keys


def run_pipeline(
    pipeline: Pipeline,
    cache: Cache,
    requested: Iterable[str] | None = None,
    progress: bool = True,
) -> RunResult:
    """Materialise the requested nodes (default: the leaves) and return their outputs."""
    started = time.perf_counter()
    keys = compute_keys(pipeline)
    records = {name: StageRecord(name, node.spec.qualified_name, keys[name], files={
        field_name: str(getattr(node.config, field_name)) for field_name in node.spec.source_files
        if getattr(node.config, field_name) not in (None, "")}) for name, node in pipeline.nodes.items()}
    wanted = list(requested) if requested is not None else pipeline.leaves()
    for name in wanted:
        if name not in pipeline.nodes:
            raise KeyError(f"requested node '{name}' is not in the pipeline; nodes: {', '.join(pipeline.nodes)}")
    values: dict[str, dict[str, Artefact]] = {}
    bar = tqdm(total=len(pipeline.nodes), desc="pipeline", unit="stage", disable=not progress, leave=False)

    def materialise(name: str) -> dict[str, Artefact]:
        if name in values:
            return values[name]
        try:
            return compute(name)
        except Interrupted:  # an upstream node's, already named
            raise
        except KeyboardInterrupt:
            raise Interrupted(name) from None

    def compute(name: str) -> dict[str, Artefact]:
        node = pipeline.nodes[name]
        record = records[name]
        bar.set_postfix_str(name)
        tick = time.perf_counter()
        outputs = cache.load(node.spec.name, keys[name], node.spec.outputs)
        if outputs is not None:
            record.status = "cached"
        else:
            inputs = {port: ([materialise(s)[p] for s, p in source] if isinstance(source, list)
                             else materialise(source[0])[source[1]])
                      for port, source in node.wiring.items()}
            for port in node.spec.optional_inputs:
                inputs.setdefault(port, None)
            tick = time.perf_counter()
            with cache.lock(node.spec.name, keys[name]):
                outputs = cache.load(node.spec.name, keys[name], node.spec.outputs)  # another process may have won
                if outputs is not None:
                    record.status = "cached"
                else:
                    cache.remove_stale_temporaries(node.spec.name, keys[name])
                    log.info("running %s (%s)", name, node.spec.qualified_name)
                    outputs = _call(node, inputs)
                    record.status = "ran"
                    record.compute_seconds = time.perf_counter() - tick
                    cache.store(node.spec.name, keys[name], outputs,
                                {**_metadata(node, keys[name]), "compute_seconds": record.compute_seconds})
        record.seconds = time.perf_counter() - tick
        values[name] = outputs
        bar.update(1)
        return outputs

    try:
        with active_cache(cache):  # content-keyed work of the stages (cache.memoised) goes into this cache
            for name in wanted:
                materialise(name)
    finally:
        bar.close()  # also on errors and Ctrl-C: no half-drawn bar before the error line
    for name, record in records.items():
        stage_name = pipeline.nodes[name].spec.name
        if record.status == "skipped" and cache.has(stage_name, keys[name]):
            record.status = "cached"
        if record.status == "cached":
            record.compute_seconds = cache.compute_seconds(stage_name, keys[name])
    return RunResult(values, records, time.perf_counter() - started, keys,
                     str(cache.directory.resolve()) if cache.enabled else None)


def _call(node: Node, inputs: dict[str, Artefact]) -> dict[str, Artefact]:
    try:
        outputs = node.spec.func(node.config, **inputs)
    except (StageError, KeyboardInterrupt):
        raise
    except (ValueError, OSError) as error:
        # Bad input data: the stage's own message says what and how to fix it.
        raise StageError(f"node '{node.name}' (stage {node.spec.qualified_name}): {error}") from error
    if not isinstance(outputs, dict) or set(outputs) != set(node.spec.outputs):
        got = sorted(outputs) if isinstance(outputs, dict) else type(outputs).__name__
        raise StageError(f"stage {node.spec.qualified_name} returned {got}, but declares outputs "
                         f"{sorted(node.spec.outputs)}")
    for port, kind in node.spec.outputs.items():
        if not isinstance(outputs[port], kind):
            raise StageError(f"stage {node.spec.qualified_name} output '{port}' is "
                             f"{type(outputs[port]).__name__}, declared {kind.__name__}")
    return outputs


def _metadata(node: Node, key: str) -> dict:
    return {
        "stage": node.spec.name,
        "version": node.spec.version,
        "node": node.name,
        "key": key,
        "code_hash": node.spec.code_hash,
        "config": node.config_dict(),
    }


__all__ = ["run_pipeline", "compute_keys", "RunResult", "StageRecord", "StageError", "InputFileError", "Interrupted"]
