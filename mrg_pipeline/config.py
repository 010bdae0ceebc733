"""Hydra wiring: where the configs live and the structured-config schemas of the stages.

Every registered stage gets a schema ``schema/<stage>`` in Hydra's config store: a
dataclass with the engine keys (``stage``, ``inputs``) plus the stage's own
config fields. A group option lists it first in its defaults
(``- /schema/filter_optimize@_here_``), so Hydra itself type-checks every
override (``filter.theta=abc`` fails at composition with Hydra's message, not
deep inside a stage) and every config field can be overridden without ``+``.
One group for all schemas, not a copy in every config group: Hydra deep-copies
the whole store for every group it lists (``--help`` lists them all).
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Dict, Optional

from hydra.core.config_store import ConfigStore

from .registry import Registry, load_plugins

CONF_DIR_ENV = "MRG_PIPELINE_CONF"
SCHEMA_GROUP = "schema"


def conf_dir() -> Path:
    """The ``conf/`` folder: $MRG_PIPELINE_CONF, else the one beside this package (source checkout)."""
    override = os.environ.get(CONF_DIR_ENV)
    if override:
        return Path(override).resolve()
    return (Path(__file__).resolve().parent.parent / "conf").resolve()


def node_schema(spec) -> type:
    """The schema dataclass of a pipeline node running ``spec``."""
    return dataclasses.make_dataclass(
        f"{spec.name}_node",
        [
            ("stage", str, dataclasses.field(default=spec.name)),
            ("inputs", Dict[str, Optional[str]], dataclasses.field(default_factory=dict)),
        ],
        bases=(spec.config,),
    )


_REGISTERED = False


def register_schemas(registry: Registry | None = None) -> None:
    """Load the plugins and store each stage's schema in every config group (idempotent)."""
    global _REGISTERED
    if _REGISTERED and registry is None:
        return
    registry = registry or load_plugins()
    store = ConfigStore.instance()
    for spec in registry.all():
        store.store(group=SCHEMA_GROUP, name=spec.name, node=node_schema(spec))
    _REGISTERED = True
