"""mrg-pipeline: multi-instance registration of robot CAD models in scans of manufacturing cells.

The engine: artefact types (``artefacts``), their MCAP codecs (``codecs``), the
stage registry (``registry``), the DAG (``dag``), the cache (``cache``), the
runner (``runner``) and the Hydra CLI (``cli``). The stages are plugins
(``plugins/`` in this repository, or any package exposing the entry-point
group ``mrg_pipeline.plugins``).
"""

__version__ = "0.1.0"
