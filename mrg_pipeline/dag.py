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

from .registry import REGISTRY, Registry, RegistryError, StageSpec, key_fields

ENGINE_KEYS = ("stage", "inputs")


class PipelineError(ValueError):
    """The pipeline config is wrong; the message lists every problem found."""


@dataclass
class Node:
    name: str
    spec: StageSpec
    config: Any                     # instance of spec.config
    wiring: dict[str, tuple[str, str]]  # input port -> (source node, source port)

    def config_dict(self) -> dict:
        return _to_plain(dataclasses.asdict(self.config))

    def key_config(self) -> dict:
        """The part of the config that can change the result (enters the cache key)."""
        full = self.config_dict()
        return {name: full[name] for name in key_fields(self.spec.config)}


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
        return [n for n, node in self.nodes.items() if any(src == name for src, _ in node.wiring.values())]

    def leaves(self) -> list[str]:
        return [n for n in self.nodes if not self.consumers(n)]


def node_entries(cfg: Mapping | DictConfig) -> dict[str, dict]:
    """The top-level entries of a config that are pipeline nodes, as plain dicts."""
    plain = OmegaConf.to_container(cfg, resolve=True) if isinstance(cfg, DictConfig) else dict(cfg)
    return {name: value for name, value in plain.items() if isinstance(value, dict) and "stage" in value}


def build_pipeline(cfg: Mapping | DictConfig, registry: Registry = REGISTRY) -> Pipeline:
    entries = node_entries(cfg)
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
        wiring: dict[str, tuple[str, str]] = {}
        for port, source in given.items():
            if port not in spec.inputs:
                problems.append(f"node '{name}' (stage {spec.qualified_name}) has no input port '{port}'; "
                                f"its inputs: {', '.join(spec.inputs) or '(none)'}")
                continue
            if source is None:
                if port not in spec.optional_inputs:
                    problems.append(f"node '{name}': input port '{port}' is required and cannot be null")
                continue
            source_node, dot, source_port = str(source).partition(".")
            if not dot or not source_port:
                problems.append(f"node '{name}': input '{port}' = '{source}' must be '<node>.<port>'")
                continue
            if source_node not in entries:
                problems.append(f"node '{name}': input '{port}' comes from unknown node '{source_node}'; "
                                f"nodes: {', '.join(entries)}")
                continue
            if source_node not in specs:
                continue  # its own error was reported above
            upstream = specs[source_node]
            if source_port not in upstream.outputs:
                problems.append(f"node '{name}': input '{port}' wants port '{source_port}' of node "
                                f"'{source_node}' (stage {upstream.qualified_name}), which has outputs: "
                                f"{', '.join(upstream.outputs)}")
                continue
            produced, expected = upstream.outputs[source_port], spec.inputs[port]
            if not issubclass(produced, expected):
                problems.append(f"node '{name}': input '{port}' expects {expected.__name__} but "
                                f"'{source_node}.{source_port}' produces {produced.__name__}")
                continue
            wiring[port] = (source_node, source_port)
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
    dependencies = {name: {src for src, _ in wiring.values()} for name, wiring in wirings.items()}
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
        port = next(p for p, (src, _) in wirings[consumer].items() if src == producer)
        hops.append(f"{producer} -> {consumer}.{port}")
    return "; ".join(reversed(hops))
