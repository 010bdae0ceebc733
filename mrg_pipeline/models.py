"""Runs with several models: the per-model part of the pipeline, repeated once per model.

A cell often holds more than one robot type. The matching chain (preprocess, correspondences,
estimator, filter) is written for one model, and stays that way: the config's ``multi_model``
section names those nodes (``per_model``) and a node that joins their results (``gather``), and
when the run has several models :func:`expand_models` rewrites the config before the DAG is built:

* one source node ``model_<name>`` (stage ``load_model``) per model;
* each per-model node ``N`` becomes ``N_<name>`` per model, wired to that model's nodes
  (``input.model`` -> ``model_<name>.model``, ``preprocess.x`` -> ``preprocess_<name>.x``);
* the gather node (``resolve_models``: every model's instances in one Registrations, conflicts
  between look-alike models resolved) is added, its per-model inputs as lists;
* every other node that read ``gather.replaces`` (``filter.registrations``) reads the gather
  node's output instead, and any other per-model output (or ``input.model``) as the list of all
  models' outputs, model after model: its stage declares those ports ``fan_in`` (export, sim,
  report, evaluate draw every model's instances in one scene).

Each copy is an ordinary node with its own cache key, so adding a model to a run reuses the
cached chain of the others, and a single-model run's DAG is exactly the config as written.

Several models come from ``input.model`` as a list (``input.model=[ur10.stl,ur5.stl]``, with
``input.model_name`` / ``input.model_units`` optionally lists too), or, for the built-in demo,
from ``input.demo.extra_robots``.
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

SECTION_KEY = "multi_model"
INPUT_NODE = "input"
MODEL_NODE_PREFIX = "model_"


class ModelsError(ValueError):
    """The models of a run are given inconsistently; the message says which setting to fix."""


def run_models(config: dict) -> list[dict]:
    """The run's models as ``{"name", "path", "robot", "units"}`` dicts (empty: one model, no expansion).

    config: the resolved config as plain containers.
    """
    node = config.get(INPUT_NODE)
    if not isinstance(node, dict):
        return []
    model = node.get("model")
    if isinstance(model, (list, tuple)):
        paths = [str(p) for p in model]
        if not paths:
            raise ModelsError("input.model is an empty list; give one model file or a list of them")
        names = _per_model(node.get("model_name"), len(paths), "input.model_name")
        units = _per_model(node.get("model_units") or node.get("units") or "m", len(paths), "input.model_units")
        models = [{"name": name or _stem(path), "path": path, "robot": None, "units": unit}
                  for path, name, unit in zip(paths, names, units)]
    elif node.get("scene") is None and model is None and (node.get("demo") or {}).get("extra_robots"):
        demo = node["demo"]
        robots = [str(demo.get("robot", "ur10")), *[str(r) for r in demo["extra_robots"]]]
        models = [{"name": _stem(robot), "path": None, "robot": robot, "units": "m"} for robot in robots]
    else:
        return []
    if len(models) < 2:
        return []
    names = [m["name"] for m in models]
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise ModelsError(f"several models are named {repeated}; name each one with input.model_name=[...] "
                          "(one name per model, in the order of input.model)")
    for name in names:
        if not name.isidentifier():
            raise ModelsError(f"model name {name!r} must be an identifier (letters, digits, _): it names "
                              "pipeline nodes and instances; set input.model_name=[...]")
    return models


def expand_models(config: dict) -> dict:
    """``config`` with the per-model nodes repeated per model (module docstring); unchanged for one model.

    config: the resolved config as plain containers; it is not modified.
    """
    models = run_models(config)
    if not models:
        return config
    section = config.get(SECTION_KEY) or {}
    per_model = _per_model_closure(config, [n for n in (section.get("per_model") or [])
                                            if isinstance(config.get(n), dict)])
    if not per_model:
        raise ModelsError(f"the run has {len(models)} models but {SECTION_KEY}.per_model names no node of the "
                          "config; list the nodes that run once per model (e.g. [preprocess, correspondences, "
                          "estimator, filter])")
    gather = section.get("gather") or {}
    gather_name, replaces = gather.get("name"), gather.get("replaces")
    if gather and not (gather_name and replaces and isinstance(gather.get("node"), dict)):
        raise ModelsError(f"{SECTION_KEY}.gather needs name, replaces (the '<node>.<port>' it stands in for) "
                          "and node (the gathering stage's node)")
    names = [m["name"] for m in models]
    taken = [f"{node}_{name}" for node in per_model for name in names] + ([gather_name] if gather else [])
    for node in taken:
        if node in config:
            raise ModelsError(f"node '{node}' exists already; rename it (or the model, or {SECTION_KEY}.gather.name)")

    def for_model(source: str, name: str) -> str:
        node, _, port = source.partition(".")
        if source == f"{INPUT_NODE}.model":
            return f"{MODEL_NODE_PREFIX}{name}.model"
        if node in per_model:
            return f"{node}_{name}.{port}"
        return source

    def per_model_source(source: str) -> bool:
        node = source.partition(".")[0]
        return source == f"{INPUT_NODE}.model" or node in per_model

    def rewire(inputs: dict) -> dict:
        rewired = {}
        for port, source in (inputs or {}).items():
            if gather and source == replaces:
                rewired[port] = f"{gather_name}.{replaces.partition('.')[2]}"
                continue
            sources = source if isinstance(source, (list, tuple)) else [source]
            if source is None or not any(isinstance(s, str) and per_model_source(s) for s in sources):
                rewired[port] = source
                continue
            # Model after model: the i-th model's sources, in the order the port lists them.
            rewired[port] = [for_model(s, name) for name in names for s in sources]
        return rewired

    expanded: dict[str, Any] = {}
    for key, value in config.items():
        if key == INPUT_NODE:
            node = copy.deepcopy(value)
            # The scene still goes through the input node; its model is the first one, whose extents
            # check the scene's units.
            if isinstance(node.get("model"), (list, tuple)):
                node["model"] = models[0]["path"]
                for field in ("model_name", "model_units"):
                    if isinstance(node.get(field), (list, tuple)):
                        node[field] = node[field][0]
            expanded[key] = node
            for model in models:
                expanded[f"{MODEL_NODE_PREFIX}{model['name']}"] = {
                    "stage": "load_model", "path": model["path"], "robot": model["robot"],
                    "units": model["units"], "name": model["name"]}
            continue
        if key in per_model:
            for name in names:
                node = copy.deepcopy(value)
                node["inputs"] = {port: _map(source, lambda s: for_model(s, name))
                                  for port, source in (node.get("inputs") or {}).items()}
                expanded[f"{key}_{name}"] = node
            if gather and key == replaces.partition(".")[0]:
                node = copy.deepcopy(gather["node"])
                node["inputs"] = {port: [for_model(s, name) for name in names for s in _as_list(source)]
                                  for port, source in (node.get("inputs") or {}).items()}
                expanded[gather_name] = node
            continue
        if isinstance(value, dict) and "stage" in value:
            node = copy.deepcopy(value)
            node["inputs"] = rewire(node.get("inputs"))
            expanded[key] = node
            continue
        expanded[key] = value
    return expanded


def _per_model_closure(config: dict, listed: list[str]) -> list[str]:
    """The listed nodes plus every node between ``input.model`` and them, in config order.

    A node that a listed node reads (directly or not) and that itself reads the model, or a
    listed node's output, is part of the per-model chain even when the list does not name it:
    an estimator group that adds helper nodes (estimator_sac, estimator_ppf) works unchanged.
    """
    nodes = {name: value for name, value in config.items() if isinstance(value, dict) and "stage" in value}

    def sources(name: str) -> list[str]:
        found = []
        for source in (nodes[name].get("inputs") or {}).values():
            for one in _as_list(source):
                if isinstance(one, str):
                    found.append(one)
        return found

    upstream_of_listed, stack = set(), list(listed)
    while stack:
        name = stack.pop()
        for source in sources(name):
            node = source.partition(".")[0]
            if node in nodes and node not in upstream_of_listed and node != INPUT_NODE:
                upstream_of_listed.add(node)
                stack.append(node)
    chain = set(listed)
    changed = True
    while changed:  # a fixpoint: reading the model or a chain node puts a node on the chain
        changed = False
        for name in upstream_of_listed - chain:
            if any(s == f"{INPUT_NODE}.model" or s.partition(".")[0] in chain for s in sources(name)):
                chain.add(name)
                changed = True
    return [name for name in config if name in chain]


def _as_list(source: Any) -> list:
    return list(source) if isinstance(source, (list, tuple)) else [source]


def _map(source: Any, function) -> Any:
    if isinstance(source, (list, tuple)):
        return [function(s) for s in source]
    return function(source) if isinstance(source, str) else source


def _per_model(value: Any, count: int, parameter: str) -> list:
    if isinstance(value, (list, tuple)):
        if len(value) != count:
            raise ModelsError(f"{parameter} has {len(value)} entries for {count} models in input.model; "
                              "give one per model, or a single value for all")
        return list(value)
    return [value] * count


def _stem(path_or_robot: str) -> str:
    path = Path(path_or_robot)
    stem = path.stem if path.suffix else path.name
    return "".join(c if c.isalnum() or c == "_" else "_" for c in stem) or "model"
