"""``python -m mrg_pipeline``: compose the Hydra config, run the DAG, write the run directory.

The run directory (Hydra's ``hydra.run.dir``, default under ``runs/``) receives
every file a stage exports (``instances.json``, ``scene.glb``, ...), plus
``manifest.json`` (per stage: key, ran/cached, seconds) and ``metrics.json``
when the scene's ground truth is known.
"""

from __future__ import annotations

import fnmatch
import json
import logging
import os
import re
import stat
import sys
from pathlib import Path

import hydra
import numpy as np
from hydra.core.hydra_config import HydraConfig
from hydra.utils import get_original_cwd
from omegaconf import DictConfig, OmegaConf

from .artefacts import FileBundle, Metrics, Registrations
from .cache import Cache, write_bytes_atomic
from .config import conf_dir, register_schemas
from .dag import Pipeline, PipelineError, build_pipeline, moved_field_message
from .models import expand_models
from .registry import RUN_FILE_FINALISERS, RegistryError, application_for, load_plugins
from .runner import Interrupted, RunResult, StageError, run_pipeline

log = logging.getLogger("mrg_pipeline")


class UserError(Exception):
    """An error the user can fix; printed as one line, exit status 2."""


# The files of a run directory that are a contract (README, "out/ then holds"), plus the
# benchmark's and the comparison's reports: a run into a used directory removes every one of
# them it does not write itself, so no file there is from an earlier run. Other files are the
# user's and stay.
RUN_OUTPUTS = ("instances.json", "instances.csv", "scene.glb", "residual.ply", "scene.xml", "model.stl",
               "scene.mcap", "top.png", "perspective.png", "report.md", "manifest.json", "metrics.json",
               "benchmark.json", "benchmark.md", "compare.json", "compare.md")
RUN_OUTPUT_PATTERNS = ("model_*.stl",)


def remove_earlier_outputs(output_dir: Path) -> list[str]:
    """Delete the contract files (and the temporaries of their atomic writes) that an earlier run
    left in ``output_dir``; returns the names removed. Called before a run writes anything."""
    if not output_dir.is_dir():
        return []
    removed = []
    for entry in output_dir.iterdir():
        temporary = re.fullmatch(r"\.(.+)\.[^.]+\.tmp", entry.name)  # write_atomic's .<name>.<random>.tmp
        owner = temporary.group(1) if temporary else entry.name
        ours = owner in RUN_OUTPUTS or any(fnmatch.fnmatchcase(owner, p) for p in RUN_OUTPUT_PATTERNS)
        if ours and (entry.is_file() or entry.is_symlink()):
            entry.unlink()
            removed.append(entry.name)
    if removed:
        log.info("removed the earlier run's %s from %s", ", ".join(sorted(removed)), output_dir)
    return sorted(removed)


def resolve_cache_dir(directory: str) -> Path:
    path = Path(directory).expanduser()
    if path.is_absolute():
        return path
    try:
        return Path(get_original_cwd()) / path
    except ValueError:  # not inside a Hydra app (tests compose configs directly)
        return Path.cwd() / path


def requested_nodes(pipeline: Pipeline) -> list[str]:
    """The leaves, plus every node producing registrations (the summary table needs them)."""
    wanted = pipeline.leaves()
    for name, node in pipeline.nodes.items():
        if Registrations in node.spec.outputs.values() and name not in wanted:
            wanted.append(name)
    return wanted


def execute(cfg: DictConfig, output_dir: Path) -> RunResult:
    """Build, run and write one pipeline run into ``output_dir``; shared by the CLI and the tests.

    ``output_dir`` then holds this run's outputs only: what an earlier run wrote there and this
    one does not (``metrics.json`` of a run with ground truth, ...) is removed first."""
    remove_earlier_outputs(output_dir)
    pipeline = build_pipeline(cfg)
    cache = Cache(resolve_cache_dir(cfg.cache.dir), enabled=cfg.cache.enabled, refresh=cfg.cache.refresh)
    result = run_pipeline(pipeline, cache, requested=requested_nodes(pipeline), progress=cfg.progress)
    output_dir.mkdir(parents=True, exist_ok=True)
    for outputs in result.outputs.values():
        for value in outputs.values():
            if isinstance(value, FileBundle):
                for name, data in value.files.items():
                    write_bytes_atomic(output_dir / name, data)
    metrics = _last_of(result, Metrics)
    if metrics is not None and metrics.scalars:
        # Strict JSON for downstream tools: an undefined mean (no hits) is null, not NaN.
        scalars = {k: (v if np.isfinite(v) else None) for k, v in metrics.scalars.items()}
        write_bytes_atomic(output_dir / "metrics.json", json.dumps(scalars, indent=2, allow_nan=False).encode())
    write_bytes_atomic(output_dir / "manifest.json", json.dumps(result.manifest(), indent=2).encode())
    exported = {name for o in result.outputs.values() for v in o.values() if isinstance(v, FileBundle) for name in v.files}
    for name in sorted(exported & set(RUN_FILE_FINALISERS)):
        # Timings and cache hits exist only once the run is over; the plugin that wrote the file adds them.
        path = output_dir / name
        text = RUN_FILE_FINALISERS[name](path.read_text(), result.manifest(),
                                         expand_models(OmegaConf.to_container(cfg, resolve=True)))
        write_bytes_atomic(path, text.encode())
    return result


def _last_of(result: RunResult, kind: type):
    found = None
    for outputs in result.outputs.values():
        for value in outputs.values():
            if isinstance(value, kind):
                found = value
    return found


def _exported_instances(result: RunResult) -> tuple[Registrations, list[str]] | None:
    """Every model's instances as the export wrote them (instances.json), in its order and names."""
    for outputs in result.outputs.values():
        for value in outputs.values():
            if isinstance(value, FileBundle) and "instances.json" in value.files:
                instances = json.loads(value.files["instances.json"])["instances"]
                nan = float("nan")
                registrations = Registrations(
                    np.array([i["T"] for i in instances], np.float64).reshape(-1, 4, 4),
                    [nan if i["score"] is None else i["score"] for i in instances],
                    [nan if i.get("overlap") is None else i["overlap"] for i in instances],
                    [nan if i.get("rmse") is None else i["rmse"] for i in instances],
                    [i.get("inlier_count", 0) for i in instances])
                return registrations, [i["name"] for i in instances]
    return None


def summary(result: RunResult, model_name: str = "instance") -> str:
    exported = _exported_instances(result)
    if exported is not None:
        registrations, names = exported
    else:
        registrations = _last_of(result, Registrations)
        names = [f"{model_name}_{index + 1:02d}" for index in range(len(registrations or []))]
    metrics = _last_of(result, Metrics)
    lines = []
    if registrations is not None:
        lines.append(f"{len(registrations)} instance(s) found")
        header = f"{'name':<12}{'x':>9}{'y':>9}{'z':>9}{'yaw deg':>9}{'score':>7}{'rmse mm':>9}"
        has_errors = metrics is not None and len(metrics.rotation_error_deg) == len(registrations)
        if has_errors:
            header += f"{'RE deg':>8}{'TE cm':>8}{'gt':>4}"
        lines.append(header)
        for index in range(len(registrations)):
            transform = registrations.transforms[index]
            yaw = np.degrees(np.arctan2(transform[1, 0], transform[0, 0]))
            row = (f"{names[index]:<12}{transform[0, 3]:9.3f}{transform[1, 3]:9.3f}"
                   f"{transform[2, 3]:9.3f}{yaw:9.1f}{registrations.scores[index]:7.2f}"
                   f"{registrations.rmse[index] * 1000:9.1f}")
            if has_errors:
                matched = int(metrics.matched_ground_truth[index])
                row += (f"{metrics.rotation_error_deg[index]:8.2f}{metrics.translation_error_m[index] * 100:8.2f}"
                        f"{matched + 1 if matched >= 0 else '-':>4}")
            lines.append(row)
    if metrics is not None and metrics.scalars:
        s = metrics.scalars

        def value(name: str) -> str:  # "-": undefined (recall without a ground-truth instance)
            number = float(s.get(name, float("nan")))
            return f"{number:.3f}" if np.isfinite(number) else "-"

        lines.append(
            f"ground truth: {int(s.get('n_gt', 0))} instance(s); one-to-one at RE<=15 deg, TE<=0.2 m: "
            f"recall {value('recall_o2o')}, precision {value('precision_o2o')}; "
            f"at RE<=2 deg, TE<=2 cm: recall {value('recall_o2o_strict')}, precision {value('precision_o2o_strict')}")
    cached = sum(r.status == "cached" for r in result.records.values())
    lines.append(f"{len(result.records)} stages ({cached} from cache) in {result.total_seconds:.1f} s")
    return "\n".join(lines)


def hydra_app(run, what: str):
    """A Hydra app over ``conf/`` that returns ``run(cfg, output_dir)``: the entry points of the CLI,
    the benchmark and the comparison. Errors a user can act on end in one line on stderr and exit
    status 2; the traceback goes to the job log for developers. Ctrl-C is one line and exit status
    130. Before Hydra parses the command line, values with non-ASCII characters are quoted for its
    lexer and the output dir is checked (Hydra's own failure there is a double traceback)."""

    @hydra.main(config_path=str(conf_dir()), config_name="config", version_base="1.3")
    def _app(cfg: DictConfig) -> float:
        try:
            return run(cfg, Path(HydraConfig.get().runtime.output_dir))
        except KeyboardInterrupt as error:
            log.debug("%s interrupted", what, exc_info=True)
            print(interrupted_message(error, bool(cfg.get("cache", {}).get("enabled", True))), file=sys.stderr)
            exit_now(130)
        except (PipelineError, RegistryError, StageError, UserError, OSError, ValueError) as error:
            log.debug("%s failed", what, exc_info=True)
            print(f"error: {error}", file=sys.stderr)
            sys.exit(2)

    def entry() -> None:
        try:
            sys.argv[1:] = quote_overrides(sys.argv[1:])
            check_output_dir(sys.argv[1:])
        except UserError as error:
            print(f"error: {error}", file=sys.stderr)
            sys.exit(2)
        try:
            share_config_store()
            register_schemas()
            try:
                check_moved_settings(sys.argv[1:])
            except UserError as error:
                print(f"error: {error}", file=sys.stderr)
                sys.exit(2)
            _app()
        except KeyboardInterrupt as error:  # while Hydra composes the config or sets up the job
            print(interrupted_message(error, True), file=sys.stderr)
            exit_now(130)

    return entry


def share_config_store() -> None:
    """Let Hydra's config repositories share its ConfigStore instead of deep-copying it (idempotent).

    Every config repository Hydra creates deep-copies the repository it wraps, and with it the
    process-wide ConfigStore singleton that holds every stage's schema: once per composition, and
    once per config group when ``--help`` lists the groups (over a hundred copies, most of
    ``--help``'s time). The copies only read the store (``ConfigStore.load`` hands out a copy of
    the node), so sharing the one instance changes no composed config.
    """
    from hydra.core.config_store import ConfigStore

    if "__deepcopy__" not in vars(ConfigStore):
        ConfigStore.__deepcopy__ = lambda self, memo: self  # type: ignore[attr-defined]


def exit_now(status: int) -> None:
    """Flush the logs and the streams and leave without interpreter finalisation. After Ctrl-C a
    native library (open3d, torch) can be stopped mid-call, and tearing the interpreter down
    around it can crash the process (SIGSEGV instead of the exit status). Every cache entry
    and output is already complete on disk (atomic writes), so nothing is lost."""
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(status)


def interrupted_message(error: KeyboardInterrupt, cache_enabled: bool) -> str:
    """The one line for Ctrl-C: which node was running (when the runner was), and what was kept."""
    node = getattr(error, "node", None) if isinstance(error, Interrupted) else None
    where = f" during {node}" if node else ""
    if not cache_enabled:
        return f"interrupted{where}; nothing was stored (cache.enabled=false)"
    return f"interrupted{where}; finished stages are cached, rerun to resume"


# --- the command line, before Hydra reads it ---------------------------------------------------

_OVERRIDE = re.compile(r"(?P<key>[~+]{0,2}[^=~+'\"\s][^=]*)=(?P<value>.*)", re.S)


def _parsed_value(override: str):
    """What Hydra's override parser reads from ``override``, or raises its OverrideParseException."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    return OverridesParser.create().parse_overrides([override])[0].value()


def _parses(override: str) -> bool:
    from hydra.errors import HydraException

    try:
        _parsed_value(override)
    except HydraException:
        return False
    return True


def _quoted(key: str, text: str) -> str | None:
    """``text`` as one Hydra quoted string that reads back as ``text`` exactly, or None."""
    escaped = text.replace("\\", "\\\\").replace("'", "\\'")
    for candidate in (f"'{text}'", f'"{text}"', f"'{escaped}'"):
        try:
            if str(_parsed_value(f"{key}={candidate}")) == text:
                return candidate
        except Exception:  # noqa: BLE001 - any parse failure: try the next form
            continue
    return None


def _quote_items(key: str, text: str) -> str | None:
    """Each comma-separated item of ``text`` that is not ASCII, quoted; None when an item is itself
    structured (brackets, braces) and so cannot be quoted without changing what it means."""
    items = []
    for item in text.split(","):
        stripped = item.strip()
        if stripped.isascii() or (len(stripped) > 1 and stripped[0] == stripped[-1] and stripped[0] in "'\""):
            items.append(item)
            continue
        if any(c in stripped for c in "[]{}"):
            return None
        quoted = _quoted(key, stripped)
        if quoted is None:
            return None
        items.append(quoted)
    return ",".join(items)


def quote_overrides(argv: list[str]) -> list[str]:
    """The command line with every override value that Hydra's lexer rejects for non-ASCII
    characters (``input.scene=in/ünï/scène.ply``) quoted (``input.scene='in/ünï/scène.ply'``),
    item by item in lists (``[a,b]``) and sweeps (``a,b``), and every plain value it rejects for
    reserved characters (``scan(1).ply``) quoted whole; everything else as given. Raises
    UserError with the form to type when a non-ASCII value is too structured to quote safely."""
    out = []
    for arg in argv:
        match = _OVERRIDE.fullmatch(arg)
        if arg.startswith("-") or match is None or _parses(arg):
            out.append(arg)
            continue
        key, value = match["key"], match["value"]
        if arg.isascii():
            # A plain name Hydra reserves characters of (scan(1).ply, a&b.ply, ~/x.ply) is quoted
            # whole; anything with list, sweep or call syntax is left to Hydra's own message.
            quoted = None if any(c in value for c in ",[]{}") else _quoted(key, value.strip())
            out.append(arg if quoted is None else f"{key}={quoted}")
            continue
        if len(value) > 1 and value[0] == "[" and value[-1] == "]":
            inner = _quote_items(key, value[1:-1])
            quoted = None if inner is None else f"[{inner}]"
        else:
            quoted = _quote_items(key, value)
        if quoted is None or not _parses(f"{key}={quoted}"):
            raise UserError(f"the override {arg!r} has non-ASCII characters, which Hydra reads only inside "
                            f"quotes; quote each path or name in it, e.g. {key}='in/scène.ply' (in the shell: "
                            f"\"{key}='in/scène.ply'\")")
        log.debug("override %r passed to Hydra as %r", arg, f"{key}={quoted}")
        out.append(f"{key}={quoted}")
    return out


# Hydra flags after which nothing is run, so no output dir is made.
_NO_RUN_FLAGS = ("--cfg", "-c", "--help", "-h", "--hydra-help", "--info", "-i", "--version",
                 "--shell-completion", "-sc")


def _unquote(value: str) -> str:
    value = value.strip()
    if len(value) > 1 and value[0] == value[-1] and value[0] in "'\"":
        return value[1:-1]
    return value


def _configured_dir(key: str) -> str | None:
    """``hydra.run.dir`` / ``hydra.sweep.dir`` as conf/config.yaml sets it (uninterpolated)."""
    try:
        value = OmegaConf.select(OmegaConf.load(conf_dir() / "config.yaml"), key)
    except Exception:  # noqa: BLE001 - no readable config: Hydra will say so itself
        return None
    return str(value) if value is not None else None


def _why_not_writable(path: Path) -> str | None:
    """Why a folder cannot be made or written at ``path`` (its nearest existing ancestor named), or None."""
    existing = path
    while True:
        try:
            mode = existing.stat().st_mode
            break
        except (FileNotFoundError, NotADirectoryError):
            if existing.parent == existing:
                return f"{existing} does not exist"
            existing = existing.parent
        except OSError as error:
            return f"{os.path.abspath(existing)}: {error.strerror or error}"
    shown = os.path.abspath(existing)
    if not stat.S_ISDIR(mode):
        return f"{shown} is not a folder"
    if not os.access(existing, os.W_OK | os.X_OK):
        return f"{shown} is not writable"
    return None


def check_output_dir(argv: list[str]) -> None:
    """Raise UserError (one line naming the dir and the override to change) when the run's output
    dir (``hydra.run.dir``, with -m ``hydra.sweep.dir``) can neither be created nor written."""
    if any(arg in _NO_RUN_FLAGS or arg.startswith(("--cfg=", "--info=")) for arg in argv):
        return
    key = "hydra.sweep.dir" if ("-m" in argv or "--multirun" in argv) else "hydra.run.dir"
    value = None
    for arg in argv:
        name, equals, given = arg.partition("=")
        if equals and name.lstrip("+") == key:
            value = _unquote(given)
    if value is None:
        value = _configured_dir(key)
    if not value:
        return
    static = value.split("${", 1)[0]  # interpolations (${now:...}) resolve later; check what precedes them
    if "${" in value:
        static = static if static.endswith("/") else os.path.dirname(static)
        if not static:
            return
    problem = _why_not_writable(Path(static))
    if problem:
        raise UserError(f"cannot write the output dir {value} ({key}): {problem}; choose another with {key}=...")


def check_moved_settings(argv: list[str]) -> None:
    """Raise UserError (one line naming the new place) for an override ``<node>.<field>=...`` of
    a field the node's stage moved elsewhere (``@stage(moved_fields=...)``), where Hydra would
    print a multi-line "Could not override". Only a command line setting such a field name pays
    for finding the node's stage: one composition of the config without those overrides."""
    from .registry import REGISTRY

    moved_names = {field for spec in REGISTRY.all() for field in spec.moved_fields}
    candidates, others = [], []
    for arg in argv:
        name, equals, value = arg.partition("=")
        node, dot, field = name.lstrip("+~").partition(".")
        if equals and dot and field in moved_names and not arg.startswith("-"):
            candidates.append((node, field, value))
        elif equals and not arg.startswith(("-", "hydra.", "hydra/", "+hydra", "~hydra")):
            others.append(arg)
    if not candidates:
        return
    from hydra import compose, initialize_config_dir

    try:
        with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
            cfg = compose("config", overrides=others)
    except Exception:  # noqa: BLE001 - sweeps or a bad override: Hydra reports those itself
        return
    for node, field, value in candidates:
        stage_name = OmegaConf.select(cfg, f"{node}.stage", default=None)
        if stage_name is None or str(stage_name) not in REGISTRY:
            continue
        spec = REGISTRY.get(str(stage_name))
        if field in spec.moved_fields:
            raise UserError(moved_field_message(node, spec, field, value))


def command_line_overrides() -> list[str]:
    """The overrides of the running Hydra app's command line, as typed; [] outside a Hydra app."""
    try:
        return list(HydraConfig.get().overrides.task)
    except Exception:  # not inside a Hydra app (tests compose configs directly)
        return []


def run_cli(cfg: DictConfig, output_dir: Path) -> float:
    """The main job: one pipeline run, or the application a plugin registered for a section of the
    config (``benchmark:``, ``compare:``: registry.section_application)."""
    remove_earlier_outputs(output_dir)
    load_plugins()
    application = application_for(cfg)
    if application is not None:
        return application(cfg, output_dir)
    result = execute(cfg, output_dir)
    configured = cfg.get("input", {}).get("model_name")
    model_name = str(configured if isinstance(configured, str) else _model_name(result))
    print(summary(result, model_name))
    print(f"outputs in {output_dir}")
    metrics = _last_of(result, Metrics)
    return float(metrics.scalars.get("f1_o2o", 0.0)) if metrics is not None and metrics.scalars else 0.0


def _model_name(result: RunResult) -> str:
    from .artefacts import TriangleMesh

    mesh = _last_of(result, TriangleMesh)
    return mesh.name if mesh is not None else "instance"


def main() -> None:
    hydra_app(run_cli, "run")()
