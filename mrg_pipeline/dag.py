"""The stage DAG, built from the Hydra config and validated before anything runs.

A node is any top-level config entry that has a ``stage`` key::

    filter:
      stage: filter_optimize          # registered stage name (optionally name@version)
      inputs:                         # input port -> "<node>.<output port>"
        hypotheses: estimator.hypotheses
        model: preprocess.model_coarse
      theta: 0.8                      # every other key is a field of the stage's config dataclass

Validation collects every problem (unknown stage, unknown/missing/mistyped port,
bad config key or value, a cycle) and raises one :class:`PipelineError` that
names the node, the stage and the port.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Mapping

from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from .registry import REGISTRY, Registry, RegistryError, StageSpec, key_values

ENGINE_KEYS = ("stage", "inputs")


class PipelineError(ValueError):
    """The pipeline config is wrong; the message lists every problem found."""


@dataclass
class Node:
    name: str
    spec: StageSpec
    config: Any                     # instance of spec.config
    # input port -> (source node, source port); a fan-in port -> a list of them, in wiring order
    wiring: dict[str, tuple[str, str] | list[tuple[str, str]]]

    def sources(self) -> list[tuple[str, str, str]]:
        """(input port, source node, source port) for every wired source, fan-in ports flattened."""
        flat = []
        for port, source in self.wiring.items():
            for node, source_port in (source if isinstance(source, list) else [source]):
                flat.append((port, node, source_port))
        return flat

    def upstream(self) -> list[str]:
        """The nodes this one reads from, each once, in wiring order."""
        return list(dict.fromkeys(node for _, node, _ in self.sources()))

    def config_dict(self) -> dict:
        return _to_plain(dataclasses.asdict(self.config))

    def key_config(self) -> dict:
        """The part of the config that can change the result (enters the cache key)."""
        return key_values(self.config, self.config_dict())


def moved_field_message(node: str, spec: StageSpec, field: str, value: Any = "...") -> str:
    """One line for a setting of ``node`` that its stage moved elsewhere (``@stage(moved_fields=...)``)."""
    return (f"{node}.{field} is no setting of stage {spec.name} any more; "
            f"set {spec.moved_fields[field]}={value} instead")


def _to_plain(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _to_plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_to_plain(v) for v in value]
    return value


@dataclass
class Pipeline:
    nodes: dict[str, Node]  # in topological order

    def consumers(self, name: str) -> list[str]:
        return [n for n, node in self.nodes.items() if name in node.upstream()]

    def leaves(self) -> list[str]:
        return [n for n in self.nodes if not self.consumers(n)]


def node_entries(cfg: Mapping | DictConfig) -> dict[str, dict]:
    """The top-level entries of a config that are pipeline nodes, as plain dicts."""
    plain = OmegaConf.to_container(cfg, resolve=True) if isinstance(cfg, DictConfig) else dict(cfg)
    return {name: value for name, value in plain.items() if isinstance(value, dict) and "stage" in value}


def build_pipeline(cfg: Mapping | DictConfig, registry: Registry = REGISTRY) -> Pipeline:
    """Validate the config's nodes and sort them; a run with several models is expanded first
    (mrg_pipeline/models.py)."""
    from .models import ModelsError, expand_models

    plain = OmegaConf.to_container(cfg, resolve=True) if isinstance(cfg, DictConfig) else dict(cfg)
    try:
        entries = node_entries(expand_models(plain))
    except ModelsError as error:
        raise PipelineError(f"invalid pipeline: {error}") from error
    problems: list[str] = []
    if not entries:
        raise PipelineError("the config defines no pipeline nodes (no top-level entry has a 'stage' key)")

    specs: dict[str, StageSpec] = {}
    configs: dict[str, Any] = {}
    for name, entry in entries.items():
        try:
            specs[name] = registry.get(str(entry["stage"]))
        except RegistryError as error:
            problems.append(f"node '{name}': {error}")
            continue
        spec = specs[name]
        fields = {k: v for k, v in entry.items() if k not in ENGINE_KEYS}
        moved = [key for key in fields if key in spec.moved_fields]
        if moved:
            problems.extend(moved_field_message(name, spec, key, fields[key]) for key in moved)
            continue
        try:
            merged = OmegaConf.merge(OmegaConf.structured(spec.config), fields)
            configs[name] = OmegaConf.to_object(merged)
        except OmegaConfBaseException as error:
            message = str(error).split("\n")[0]
            known = ", ".join(f.name for f in dataclasses.fields(spec.config))
            problems.append(f"node '{name}' (stage {spec.qualified_name}): bad config: {message} "
                            f"(its fields: {known})")

    wirings: dict[str, dict[str, tuple[str, str]]] = {}
    for name, spec in specs.items():
        given = entries[name].get("inputs") or {}
        if not isinstance(given, dict):
            problems.append(f"node '{name}': 'inputs' must map input ports to '<node>.<port>'")
            continue
        wiring: dict[str, tuple[str, str] | list[tuple[str, str]]] = {}
        for port, source in given.items():
            if port not in spec.inputs:
                problems.append(f"node '{name}' (stage {spec.qualified_name}) has no input port '{port}'; "
                                f"its inputs: {', '.join(spec.inputs) or '(none)'}")
                continue
            if source is None:
                if port not in spec.optional_inputs:
                    problems.append(f"node '{name}': input port '{port}' is required and cannot be null")
                continue
            if isinstance(source, (list, tuple)):
                if port not in spec.fan_in:
                    problems.append(f"node '{name}': input port '{port}' takes one source, got a list {list(source)}")
                    continue
                if not source:
                    problems.append(f"node '{name}': fan-in input '{port}' is an empty list; wire at least one source")
                    continue
            resolved = [_resolve_source(name, port, str(one), spec, entries, specs, problems)
                        for one in (source if isinstance(source, (list, tuple)) else [source])]
            if any(r is None for r in resolved):
                continue
            wiring[port] = resolved if port in spec.fan_in else resolved[0]
        for port in spec.inputs:
            if port not in given and port not in spec.optional_inputs:
                problems.append(f"node '{name}' (stage {spec.qualified_name}): input port '{port}' "
                                f"({spec.inputs[port].__name__}) is not wired; add inputs.{port}: <node>.<port>")
        wirings[name] = wiring

    if problems:
        raise PipelineError("invalid pipeline:\n  - " + "\n  - ".join(problems))

    order = _topological_order(entries, wirings)
    return Pipeline({name: Node(name, specs[name], configs[name], wirings[name]) for name in order})


def _topological_order(entries: dict, wirings: dict[str, dict[str, tuple[str, str]]]) -> list[str]:
    """Kahn's algorithm; ties broken by config order so runs are reproducible."""
    position = {name: i for i, name in enumerate(entries)}
    dependencies = {name: {src for src, _ in _flat(wiring)} for name, wiring in wirings.items()}
    order: list[str] = []
    ready = sorted((n for n, deps in dependencies.items() if not deps), key=position.get)
    remaining = {n: set(deps) for n, deps in dependencies.items() if deps}
    while ready:
        current = ready.pop(0)
        order.append(current)
        for name in list(remaining):
            remaining[name].discard(current)
            if not remaining[name]:
                del remaining[name]
                ready.append(name)
        ready.sort(key=position.get)
    if remaining:
        raise PipelineError("invalid pipeline: the stages form a cycle: " + _describe_cycle(remaining, wirings))
    return order


def _describe_cycle(remaining: dict[str, set[str]], wirings) -> str:
    start = sorted(remaining)[0]
    path, seen = [start], {start}
    current = start
    while True:
        current = sorted(d for d in remaining[current] if d in remaining)[0]
        if current in seen:
            path = path[path.index(current):] + [current]
            break
        path.append(current)
        seen.add(current)
    hops = []
    for producer, consumer in zip(path[1:], path[:-1]):
        # the path walks from a consumer to its producer; report it in data-flow order
        port = next(p for p, source in wirings[consumer].items()
                    if producer in {src for src, _ in _flat({p: source})})
        hops.append(f"{producer} -> {consumer}.{port}")
    return "; ".join(reversed(hops))


def _flat(wiring: dict) -> list[tuple[str, str]]:
    return [one for source in wiring.values() for one in (source if isinstance(source, list) else [source])]


def _group_hint(node: str) -> str:
    """How to add a missing node that is a config group with no option selected (the default MRG
    pipeline has no ``correspondences`` node, which correspondence-based estimators read)."""
    from .config import conf_dir

    group = conf_dir() / node
    options = sorted(p.stem for p in group.glob("*.yaml")) if group.is_dir() else []
    if not options:
        return ""
    return f" (a config group with no option selected: add the node with `{node}={options[0]}`; " \
           f"options: {', '.join(options)})"


def _resolve_source(name: str, port: str, source: str, spec: StageSpec, entries: dict, specs: dict,
                    problems: list[str]) -> tuple[str, str] | None:
    """'<node>.<port>' checked against the upstream stage's outputs and this port's type."""
    source_node, dot, source_port = source.partition(".")
    if not dot or not source_port:
        problems.append(f"node '{name}': input '{port}' = '{source}' must be '<node>.<port>'")
        return None
    if source_node not in entries:
        problems.append(f"node '{name}': input '{port}' comes from unknown node '{source_node}'; "
                        f"nodes: {', '.join(entries)}{_group_hint(source_node)}")
        return None
    if source_node not in specs:
        return None  # its own error was reported already
    upstream = specs[source_node]
    if source_port not in upstream.outputs:
        problems.append(f"node '{name}': input '{port}' wants port '{source_port}' of node "
                        f"'{source_node}' (stage {upstream.qualified_name}), which has outputs: "
                        f"{', '.join(upstream.outputs)}")
        return None
    produced, expected = upstream.outputs[source_port], spec.inputs[port]
    if not issubclass(produced, expected):
        problems.append(f"node '{name}': input '{port}' expects {expected.__name__} but "
                        f"'{source_node}.{source_port}' produces {produced.__name__}")
        return None
    return source_node, source_port
