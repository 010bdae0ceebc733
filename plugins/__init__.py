"""The built-in stages of mrg-pipeline, one package per stage family.

Importing this package registers its stages (that is what the engine's
``load_plugins()`` does, through the ``mrg_pipeline.plugins`` entry point
``builtin``); importing the engine alone registers nothing.
"""

from importlib import import_module

STAGE_MODULES = (
    "plugins.io",
    "plugins.preprocess",
    "plugins.features",
    "plugins.estimators",
    "plugins.mrg",
    "plugins.filter",
    "plugins.articulate",
    "plugins.export",
    "plugins.evaluate",
    "plugins.dataset",
    "plugins.adapt",
    "plugins.benchmark",
)

for _module in STAGE_MODULES:
    import_module(_module)
