"""Content-addressed cache of stage outputs in MCAP files.

A stage's key is a sha256 chained from its name, declared version, code hash,
the canonical JSON of the result-affecting part of its resolved config, and the
keys of its inputs (for a source stage, the content hashes of the files it
reads). Entries live at ``<cache dir>/<stage>/<key>.mcap``.

Writes go to a temporary file in the same folder, are fsynced and renamed, so
readers only ever see complete files and two writers of one key both leave a
valid entry. A per-key lock file makes a second process wait for the first and
reuse its result instead of computing it again (parallel sweeps).

Work that depends on content alone, not on where it sits in a pipeline (a model's decimated
mesh, the same for every scan of that robot), is kept by :func:`memoised` under
``<cache dir>/memo/<namespace>/<key>.npz``, keyed by that content, so a second scan of the same
robot reuses it although its stage's key (which follows the scan) is new.
"""

from __future__ import annotations

import collections
import contextlib
import contextvars
import errno
import fcntl
import hashlib
import json
import logging
import os
import tempfile
import threading
import zipfile
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np

from .artefacts import Artefact
from .codecs import CorruptEntryError, has_footer, read_artefacts, read_metadata, write_artefacts

log = logging.getLogger(__name__)

KEY_SCHEMA_VERSION = "1"


def canonical_json(value: Any) -> str:
    return json.dumps(value, sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=True)


def stage_key(
    name: str, version: str, code_hash: str, config: dict, input_keys: dict[str, str | list[str] | None],
    file_hashes: dict[str, str | None],
) -> str:
    """sha256 hex digest identifying one stage computation."""
    material = {
        "schema": KEY_SCHEMA_VERSION,
        "stage": name,
        "version": version,
        "code": code_hash,
        "config": config,
        "inputs": input_keys,
        "files": file_hashes,
    }
    return hashlib.sha256(canonical_json(material).encode()).hexdigest()


def file_content_hash(path: str | os.PathLike, block_size: int = 1 << 22) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as stream:
        while True:
            block = stream.read(block_size)
            if not block:
                break
            digest.update(block)
    return digest.hexdigest()


class CacheWriteError(OSError):
    pass


class Cache:
    """The on-disk cache. ``enabled=False`` computes everything and stores nothing;
    ``refresh=True`` recomputes everything and overwrites the entries."""

    def __init__(self, directory: str | os.PathLike, enabled: bool = True, refresh: bool = False) -> None:
        self.directory = Path(directory)
        self.enabled = enabled
        self.refresh = refresh

    def path(self, stage: str, key: str) -> Path:
        return self.directory / stage / f"{key}.mcap"

    def has(self, stage: str, key: str) -> bool:
        """True if a complete-looking entry exists (footer check only; full CRC checks happen on load)."""
        return self.enabled and not self.refresh and has_footer(self.path(stage, key))

    def load(self, stage: str, key: str, ports: dict[str, type[Artefact]]) -> dict[str, Artefact] | None:
        """The cached outputs, or None when absent. A corrupt entry is removed with a warning."""
        if not self.enabled or self.refresh:
            return None
        path = self.path(stage, key)
        if not path.exists():
            return None
        try:
            return read_artefacts(path, ports)
        except CorruptEntryError as error:
            log.warning("cache entry %s is corrupt (%s); removing it and recomputing", path, error)
            with contextlib.suppress(FileNotFoundError):
                path.unlink()
            return None

    def store(self, stage: str, key: str, outputs: dict[str, Artefact], metadata: dict[str, Any]) -> Path | None:
        if not self.enabled:
            return None
        path = self.path(stage, key)
        write_atomic(path, lambda stream: write_artefacts(stream, outputs, metadata))
        return path

    def compute_seconds(self, stage: str, key: str) -> float | None:
        """How long the stage took when it computed this entry (recorded in its metadata)."""
        try:
            value = read_metadata(self.path(stage, key)).get("compute_seconds")
        except (CorruptEntryError, OSError):
            return None
        return None if value is None else float(value)

    def remove_stale_temporaries(self, stage: str, key: str) -> None:
        """Delete temporary files a killed writer of this key left behind (call holding the key's lock)."""
        folder = self.path(stage, key).parent
        for leftover in folder.glob(f".{key}.mcap.*.tmp"):
            with contextlib.suppress(FileNotFoundError):
                leftover.unlink()

    @contextlib.contextmanager
    def lock(self, stage: str, key: str) -> Iterator[None]:
        """Exclusive lock for computing one key (advisory; a no-op when the cache is off)."""
        if not self.enabled:
            yield
            return
        lock_path = self.path(stage, key).with_suffix(".lock")
        lock_path.parent.mkdir(parents=True, exist_ok=True)
        with open(lock_path, "a+b") as handle:
            try:
                fcntl.flock(handle.fileno(), fcntl.LOCK_EX)
            except OSError:  # filesystems without flock (some NFS): the atomic rename still keeps entries valid
                pass
            try:
                yield
            finally:
                with contextlib.suppress(OSError):
                    fcntl.flock(handle.fileno(), fcntl.LOCK_UN)


def write_atomic(path: str | os.PathLike, write) -> None:
    """Write a file by ``write(stream)`` into a temporary sibling, fsync, then rename over ``path``.

    On any failure (a full disk included) the temporary file is removed and nothing at
    ``path`` changes; the error says which file could not be written.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    descriptor, temporary = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        # mkstemp creates 0600; the file gets the mode open() would give it, so that other users
        # can read outputs and entries of a shared cache when the umask allows it.
        os.fchmod(descriptor, 0o666 & ~current_umask())
        with os.fdopen(descriptor, "wb") as stream:
            write(stream)
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(temporary, path)
    except BaseException as error:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(temporary)
        if isinstance(error, OSError) and error.errno in (errno.ENOSPC, errno.EDQUOT):
            raise CacheWriteError(error.errno, f"no space left to write {path}; free disk space or move "
                                  f"the cache (cache.dir=...)") from error
        raise


def current_umask() -> int:
    """The process's umask, read without changing it where /proc allows (os.umask can only set it)."""
    try:
        with open("/proc/self/status") as status:
            for line in status:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)  # no /proc: set and restore (not atomic, so only as the fallback)
    os.umask(mask)
    return mask


def write_bytes_atomic(path: str | os.PathLike, data: bytes) -> None:
    write_atomic(path, lambda stream: stream.write(data))


# --- content-keyed memo -------------------------------------------------------------------

_ACTIVE: contextvars.ContextVar[Cache | None] = contextvars.ContextVar("mrg_pipeline_active_cache", default=None)
# The last few results in this process, for runs without a cache and for a sweep's later jobs: a
# handful of meshes, a few MB each.
_MEMO_ENTRIES = 16
_memo: collections.OrderedDict[tuple[str, str], dict[str, np.ndarray]] = collections.OrderedDict()
_memo_lock = threading.Lock()


@contextlib.contextmanager
def active_cache(cache: Cache | None) -> Iterator[None]:
    """Within the block, :func:`memoised` keeps its results in ``cache`` (the runner sets the run's)."""
    token = _ACTIVE.set(cache)
    try:
        yield
    finally:
        _ACTIVE.reset(token)


def memo_key(*parts: bytes | str) -> str:
    """sha256 hex of the parts, each length-prefixed (so ("ab", "c") and ("a", "bc") differ)."""
    digest = hashlib.sha256()
    for part in parts:
        data = part.encode() if isinstance(part, str) else bytes(part)
        digest.update(len(data).to_bytes(8, "little"))
        digest.update(data)
    return digest.hexdigest()


def memoised(namespace: str, key: str, compute: Callable[[], dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """``compute()`` (a dict of arrays), or the arrays an earlier call with this key stored.

    ``key`` must cover everything the result depends on (the content, the parameters, the code
    and library versions: :func:`memo_key`); results are exact (``.npz``, dtypes kept). Looked up
    in this process first, then in the active cache's ``memo/<namespace>/<key>.npz``; a new result
    goes to both. With the cache off nothing is written to disk, with ``refresh`` the entry is
    recomputed and overwritten; an unreadable entry is recomputed. Returns fresh copies: callers
    may modify them.
    """
    cache = _ACTIVE.get()
    use_disk = cache is not None and cache.enabled
    with _memo_lock:
        found = _memo.get((namespace, key)) if not (use_disk and cache.refresh) else None
        if found is not None:
            _memo.move_to_end((namespace, key))
    path = cache.directory / "memo" / namespace / f"{key}.npz" if use_disk else None
    if found is None and path is not None and not cache.refresh and path.is_file():
        try:
            with np.load(path, allow_pickle=False) as stored:
                found = {name: stored[name] for name in stored.files}
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as error:
            log.warning("memo entry %s is unreadable (%s); recomputing it", path, error)
            found = None
    if found is None:
        found = {name: np.asarray(value) for name, value in compute().items()}
        if path is not None:
            try:
                write_atomic(path, lambda stream: np.savez(stream, **found))
            except OSError as error:  # a read-only shared cache: the result is still right
                log.warning("could not store memo entry %s (%s)", path, error)
    with _memo_lock:
        _memo[(namespace, key)] = found
        _memo.move_to_end((namespace, key))
        while len(_memo) > _MEMO_ENTRIES:
            _memo.popitem(last=False)
    return {name: value.copy() for name, value in found.items()}


def clear_memo() -> None:
    """Forget this process's memoised results (the disk entries stay)."""
    with _memo_lock:
        _memo.clear()
