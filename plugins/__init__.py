"""The built-in plugins of mrg-pipeline: one package per stage family, a geometry library and the
application layer.

``STAGE_MODULES`` is the one list of what registers with the engine: every module that defines a
stage (``@stage``) or an application (``@section_application``), in pipeline order. Importing
this package imports them (that is what the engine's ``load_plugins()`` does, through the
``mrg_pipeline.plugins`` entry point ``builtin``); importing the engine alone registers nothing,
and a family's package ``__init__`` imports nothing. A new stage module goes into this list
(tests/mrg_pipeline/test_layers.py fails for one that is missing).
"""

from importlib import import_module

STAGE_MODULES = (
    "plugins.io.inputs",
    "plugins.preprocess.preprocess",
    "plugins.features.fpfh",
    "plugins.estimators.sequential_ransac",
    "plugins.estimators.tlinkage",
    "plugins.estimators.ransacov",
    "plugins.estimators.ecc",
    "plugins.estimators.spectral_compat",
    "plugins.estimators.pointclm",
    "plugins.estimators.consac",
    "plugins.estimators.ppf",
    "plugins.estimators.union",
    "plugins.estimators.direct",
    "plugins.mrg.weights",
    "plugins.mrg.matching",
    "plugins.mrg.train_mrg",
    "plugins.filter.filter_optimize",
    "plugins.filter.resolve_models",
    "plugins.articulate.articulate",
    "plugins.export.scene",
    "plugins.export.sim",
    "plugins.export.report",
    "plugins.evaluate.metrics",
    "plugins.dataset.synthetic.load_scene",
    "plugins.dataset.scan2cad.load_pair",
    "plugins.adapt.adapt",
    "plugins.benchmark",
)

for _module in STAGE_MODULES:
    import_module(_module)
