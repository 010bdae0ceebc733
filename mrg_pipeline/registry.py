"""Plugin registry: stages declare a name, a version, typed ports and a config dataclass.

A stage is a plain function ``func(config, **inputs) -> dict[port, Artefact]``
registered with :func:`stage`. Stages of this repository live in ``plugins/``;
packages outside it register theirs through the entry-point group
``mrg_pipeline.plugins`` (each entry point names a module to import). Nothing is
imported until :func:`load_plugins` is called, so importing the engine has no
side effects.

Names are versioned (``name@version``): the registry can hold several versions
of one stage; a config that says ``stage: name`` gets the highest version.
"""

from __future__ import annotations

import ast
import dataclasses
import functools
import hashlib
import importlib
import importlib.util
import inspect
import logging
import sys
from dataclasses import dataclass, field
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any, Callable

from .artefacts import Artefact

log = logging.getLogger(__name__)

ENTRY_POINT_GROUP = "mrg_pipeline.plugins"


class RegistryError(ValueError):
    """A stage is declared wrongly or looked up by a name that does not exist."""


def non_key(default: Any = dataclasses.MISSING, **kwargs) -> Any:
    """A config field that cannot change a stage's result (workers, logging, progress bars).

    Such fields stay out of the cache key, so changing them reuses cached results.
    """
    metadata = dict(kwargs.pop("metadata", {}) or {})
    metadata["cache_key"] = False
    return field(default=default, metadata=metadata, **kwargs)


def resolved_key(default: Any, resolve: Callable[[Any], Any], **kwargs) -> Any:
    """A config field whose key value is ``resolve(config)``, not the value as written.

    This is for a setting such as ``auto`` that each machine turns into a concrete choice (bfloat16 on
    one CPU, float32 on another). The key then says what was computed, and a cache shared between
    machines keeps the two results apart. ``resolve`` gets the whole config and may raise ValueError
    for a bad value.
    """
    metadata = dict(kwargs.pop("metadata", {}) or {})
    metadata["key_value"] = resolve
    return field(default=default, metadata=metadata, **kwargs)


def key_fields(config_cls: type) -> list[str]:
    return [f.name for f in dataclasses.fields(config_cls) if f.metadata.get("cache_key", True)]


def key_values(config: Any, values: dict) -> dict:
    """The key fields of ``config`` (a stage config instance), taken from ``values`` (its plain dict),
    with resolved_key fields replaced by what they resolve to."""
    out = {}
    for f in dataclasses.fields(config):
        if not f.metadata.get("cache_key", True):
            continue
        resolve = f.metadata.get("key_value")
        out[f.name] = values[f.name] if resolve is None else resolve(config)
    return out


@dataclass(frozen=True)
class StageSpec:
    """Everything the engine knows about one registered stage."""

    name: str
    version: str
    func: Callable[..., dict[str, Artefact]]
    inputs: dict[str, type[Artefact]]
    outputs: dict[str, type[Artefact]]
    config: type
    source_files: tuple[str, ...] = ()
    optional_inputs: tuple[str, ...] = ()
    code_dependencies: tuple[str, ...] = ()
    fan_in: tuple[str, ...] = ()
    moved_fields: dict[str, str] = dataclasses.field(default_factory=dict)
    description: str = ""

    @property
    def qualified_name(self) -> str:
        return f"{self.name}@{self.version}"

    @property
    def code_hash(self) -> str:
        """sha256 over the source of the stage's module and of every module it imports,
        transitively (read from the import statements, lazy ones included): those of its own
        top-level package (``plugins``) and the engine modules stages compute with (artefacts,
        geometry). Modules and packages named in ``code_dependencies`` are covered whole, with
        what they import.

        Part of the cache key, so editing a stage's code, or a helper it imports from its own
        package, a shared library or the geometric core, invalidates its cached results even when
        its author forgot to bump ``version``; editing a module it does not import (a training
        script beside an inference stage) leaves them valid.
        """
        return _code_hash(self.func.__module__, self.code_dependencies)

    @property
    def code_files(self) -> list[Path]:
        """The source files :attr:`code_hash` covers, in the order it reads them."""
        return _code_files(self.func.__module__, self.code_dependencies)


# Engine modules whose code can change a stage's numbers; a stage's key covers those of them it
# imports. The rest of the engine (registry, runner, cache, codecs, cli) moves results without
# computing them, and every stage imports the registry: following it would tie every cached
# result to the engine's bookkeeping.
SHARED_CODE = ("mrg_pipeline.artefacts", "mrg_pipeline.geometry")
_CODE_HASHES: dict[str, str] = {}


def module_code_hash(module_name: str) -> str:
    """sha256 over the source of ``module_name`` and of what it imports, as a stage's
    :attr:`StageSpec.code_hash` covers its module: the key of something a module makes that no
    stage computes (plugins.dataset's generated datasets), so that editing its code, or what it
    imports, makes it again."""
    return _code_hash(module_name)


def _code_hash(module_name: str, dependencies: tuple[str, ...] = ()) -> str:
    cache_key = module_name + "|" + ",".join(dependencies)
    if cache_key not in _CODE_HASHES:
        digest = hashlib.sha256()
        for path in _code_files(module_name, dependencies):
            digest.update(str(path.name).encode())
            digest.update(path.read_bytes() if path.is_file() else module_name.encode())
        _CODE_HASHES[cache_key] = digest.hexdigest()
    return _CODE_HASHES[cache_key]


def _code_files(module_name: str, dependencies: tuple[str, ...] = ()) -> list[Path]:
    """The stage module's file, then the files of ``dependencies`` (a package: every module in
    it), then what they import transitively (sorted), then the engine modules of
    :data:`SHARED_CODE` among those imports."""
    own = [(module_name, _module_file(module_name))]
    own += [pair for d in dependencies for pair in _package_modules(d)]
    paths = list(dict.fromkeys(path for _, path in own))
    namespace = module_name.split(".")[0]
    imported = _imported_closure([name for name, _ in own], (namespace, "mrg_pipeline"))
    engine = [name for name in SHARED_CODE if name in imported]
    imported = {name for name in imported if name.split(".")[0] == namespace}
    imported |= _parent_packages(module_name)
    paths += sorted({_module_path(name) for name in imported} - set(paths) - {None})
    return [*paths, *(_module_file(m) for m in engine)]


def _module_file(module_name: str) -> Path:
    module = importlib.import_module(module_name)
    return Path(inspect.getsourcefile(module) or module_name)


def _package_modules(module_name: str) -> list[tuple[str, Path]]:
    """``module_name``'s file, or for a package every module in it, with their module names;
    found on disk where it can be (naming the generator of a dataset must not run it)."""
    own = _module_path(module_name) or _module_file(module_name)
    if own.name != "__init__.py":
        return [(module_name, own)]
    modules = []
    for path in sorted(own.parent.rglob("*.py")):
        parts = list(path.relative_to(own.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        modules.append((".".join([module_name, *parts]), path))
    return modules


def _parent_packages(module_name: str) -> set[str]:
    """The packages importing ``module_name`` runs, the top-level one left out (it imports every
    stage family)."""
    parts = module_name.split(".")
    return {".".join(parts[:end]) for end in range(2, len(parts))}


@functools.lru_cache(maxsize=None)
def _module_path(module_name: str) -> Path | None:
    """The source file of ``module_name`` (``a/b.py`` or ``a/b/__init__.py`` under its top-level
    package's folder) if there is one, else None. Found on disk, nothing imported: a stage's
    key must not load torch because a module it names does."""
    top, _, rest = module_name.partition(".")
    root = sys.modules.get(top)
    if root is None or not getattr(root, "__path__", None):
        return None
    base = Path(list(root.__path__)[0]).joinpath(*rest.split(".")) if rest else Path(list(root.__path__)[0])
    for path in (base.with_suffix(".py") if rest else None, base / "__init__.py"):
        if path is not None and path.is_file():
            return path
    return None


@functools.lru_cache(maxsize=None)
def _imports_of(module_name: str, namespaces: tuple[str, ...]) -> frozenset[str]:
    """The modules of ``namespaces`` (top-level packages) that ``module_name``'s import
    statements load: each module named and its parent packages, the top-level packages
    themselves left out (``plugins`` imports every stage family)."""
    path = _module_path(module_name)
    if path is None:
        return frozenset()
    package = module_name if path.name == "__init__.py" else module_name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_bytes(), str(path))):
        if isinstance(node, ast.Import):
            candidates = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = importlib.util.resolve_name("." * node.level + (node.module or ""), package) if node.level \
                else node.module or ""
            candidates = [base, *(f"{base}.{alias.name}" for alias in node.names)]
        else:
            continue
        for name in candidates:
            parts = name.split(".")
            if parts[0] not in namespaces or _module_path(name) is None:
                continue
            # Importing a.b.c runs a/b/__init__.py too.
            found.update(".".join(parts[:end]) for end in range(2, len(parts) + 1))
    return frozenset(found)


def _imported_closure(modules: list[str], namespaces: tuple[str, ...]) -> set[str]:
    """Every module of ``namespaces`` that ``modules`` import, directly or through each other."""
    seen, stack = set(), list(modules)
    while stack:
        name = stack.pop()
        if name in seen:
            continue
        seen.add(name)
        stack.extend(_imports_of(name, namespaces) - seen)
    return seen - set(modules)


class Registry:
    def __init__(self) -> None:
        self._stages: dict[str, dict[str, StageSpec]] = {}

    def add(self, spec: StageSpec) -> None:
        versions = self._stages.setdefault(spec.name, {})
        existing = versions.get(spec.version)
        if existing is not None and existing.func is not spec.func:
            if (existing.func.__module__, existing.func.__qualname__) != (spec.func.__module__, spec.func.__qualname__):
                raise RegistryError(
                    f"stage {spec.qualified_name} is registered twice: by {existing.func.__module__} "
                    f"and by {spec.func.__module__}; bump the version or rename one of them"
                )
        versions[spec.version] = spec

    def get(self, name: str) -> StageSpec:
        base, _, version = name.partition("@")
        versions = self._stages.get(base)
        if not versions:
            known = ", ".join(sorted(self._stages)) or "(none: were the plugins loaded?)"
            raise RegistryError(f"unknown stage '{base}'; registered stages: {known}")
        if version:
            if version not in versions:
                raise RegistryError(
                    f"stage '{base}' has no version '{version}'; versions: {', '.join(sorted(versions))}"
                )
            return versions[version]
        return versions[max(versions, key=_version_sort_key)]

    def all(self) -> list[StageSpec]:
        return [spec for name in sorted(self._stages) for _, spec in sorted(self._stages[name].items())]

    def __contains__(self, name: str) -> bool:
        try:
            self.get(name)
        except RegistryError:
            return False
        return True


def _version_sort_key(version: str) -> tuple:
    return tuple(int(p) if p.isdigit() else p for p in version.split("."))


REGISTRY = Registry()

# Run-file finalisers: file name -> f(text, manifest, resolved config) -> text. They let a plugin
# complete a file it exported with what only exists after the run (timings, cache hits), without
# the engine knowing the file's format.
RUN_FILE_FINALISERS: dict[str, Callable[[str, dict, dict], str]] = {}


def run_file_finaliser(file_name: str) -> Callable:
    """Decorator: register ``f(text, manifest, config) -> text`` for an exported text file."""

    def decorate(func: Callable[[str, dict, dict], str]) -> Callable[[str, dict, dict], str]:
        RUN_FILE_FINALISERS[file_name] = func
        return func

    return decorate


# Applications over the engine: a top-level config section -> f(cfg, output_dir) -> float (the
# objective a Hydra sweeper maximises). ``python -m mrg_pipeline`` hands a config holding such a
# section (``benchmark:``, ``compare:``) to its application instead of running one pipeline; a
# config with several goes to the one of highest priority (a comparison runs benchmarks).
SECTION_APPLICATIONS: dict[str, tuple[int, Callable[[Any, Path], float]]] = {}


def section_application(section: str, *, priority: int = 0) -> Callable:
    """Decorator: run ``f(cfg, output_dir) -> float`` for configs with a top-level ``section``."""

    def decorate(func: Callable[[Any, Path], float]) -> Callable[[Any, Path], float]:
        SECTION_APPLICATIONS[section] = (priority, func)
        return func

    return decorate


def application_for(config: Any) -> Callable[[Any, Path], float] | None:
    """The application registered for a section ``config`` holds (highest priority first), or None."""
    present = [(priority, section) for section, (priority, _) in SECTION_APPLICATIONS.items()
               if config.get(section) is not None]
    if not present:
        return None
    return SECTION_APPLICATIONS[max(present)[1]][1]


def stage(
    name: str,
    *,
    version: str,
    inputs: dict[str, type[Artefact]],
    outputs: dict[str, type[Artefact]],
    config: type,
    source_files: tuple[str, ...] = (),
    optional_inputs: tuple[str, ...] = (),
    code_dependencies: tuple[str, ...] = (),
    fan_in: tuple[str, ...] = (),
    moved_fields: dict[str, str] | None = None,
    registry: Registry | None = None,
) -> Callable:
    """Register ``func(config, **inputs) -> {output port: artefact}`` as a pipeline stage.

    source_files: names of config fields that hold paths of files the stage reads;
        their content hashes enter the cache key (for source stages).
    optional_inputs: input ports that may be left unwired (the stage gets None).
    code_dependencies: modules or packages whose code can change the result although the stage's
        module does not import them, not even inside a function (what it imports is found by
        itself: the stages of this repository need none); their source enters the code hash.
    fan_in: input ports wired to a list of sources (``[a.port, b.port]``; a single source is a list
        of one); the stage gets a list of artefacts in wiring order. How a run with several models
        gathers every model's result into one export (see mrg_pipeline/models.py).
    moved_fields: former config fields -> where the setting went (``{"checkpoint":
        "mrg_weights.checkpoint"}``): setting one fails in one line naming the new place, on the
        command line (cli.py) and in a config (dag.py), instead of an unknown-key error.
    """
    if "@" in name or not name.isidentifier():
        raise RegistryError(f"stage name {name!r} must be an identifier (the version goes in version=)")
    if not dataclasses.is_dataclass(config):
        raise RegistryError(f"stage '{name}': config must be a dataclass, got {config!r}")
    for port, kind in {**inputs, **outputs}.items():
        if not (isinstance(kind, type) and issubclass(kind, Artefact)):
            raise RegistryError(f"stage '{name}': port '{port}' must be typed with an Artefact class, got {kind!r}")
    no_default = [f.name for f in dataclasses.fields(config)
                  if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
    if no_default:
        raise RegistryError(f"stage '{name}': config fields {no_default} need defaults (they are Hydra schemas)")
    config_names = {f.name for f in dataclasses.fields(config)}
    for file_field in source_files:
        if file_field not in config_names:
            raise RegistryError(f"stage '{name}': source_files names '{file_field}', which is not a config field")
    for port in optional_inputs:
        if port not in inputs:
            raise RegistryError(f"stage '{name}': optional input '{port}' is not an input port")
    for port in fan_in:
        if port not in inputs:
            raise RegistryError(f"stage '{name}': fan-in input '{port}' is not an input port")
    for old in moved_fields or {}:
        if old in config_names:
            raise RegistryError(f"stage '{name}': moved field '{old}' is still a config field")

    def decorate(func: Callable) -> Callable:
        parameters = inspect.signature(func).parameters
        missing = [port for port in inputs if port not in parameters]
        if missing:
            raise RegistryError(f"stage '{name}': function {func.__qualname__} lacks parameters for inputs {missing}")
        spec = StageSpec(
            name=name, version=str(version), func=func, inputs=dict(inputs), outputs=dict(outputs),
            config=config, source_files=tuple(source_files), optional_inputs=tuple(optional_inputs),
            code_dependencies=tuple(code_dependencies), fan_in=tuple(fan_in),
            moved_fields=dict(moved_fields or {}), description=(inspect.getdoc(func) or "").split("\n\n")[0],
        )
        (registry or REGISTRY).add(spec)
        func.stage_spec = spec  # type: ignore[attr-defined]
        return func

    return decorate


_LOADED = False


def load_plugins(force: bool = False) -> Registry:
    """Import the built-in stages and every module named in the ``mrg_pipeline.plugins`` entry points."""
    global _LOADED
    if _LOADED and not force:
        return REGISTRY
    names = set()
    for entry in entry_points(group=ENTRY_POINT_GROUP):
        names.add(entry.name)
        try:
            entry.load()
        except Exception as error:  # a broken third-party plugin must not hide the others
            raise RegistryError(f"plugin entry point '{entry.name}' ({entry.value}) failed to import: {error}") from error
    if "builtin" not in names:
        # Running from a source checkout that was not pip-installed: the built-in plugins are still ours.
        importlib.import_module("plugins")
    _LOADED = True
    return REGISTRY
