"""The application layer: the benchmark, the method comparison and the paper's figures.

    benchmark.py  the configured pipeline over every scene of a split, scored per tier
                  (``python -m mrg_pipeline +experiment=benchmark``)
    compare.py    the benchmark once per estimator or ablation row on the same inputs
                  (``python -m mrg_pipeline +experiment=compare_methods``, ``+experiment=ablation_*``)
    figures.py    the comparison's plots (paper Fig. 11, Fig. 12, Table 10)
    posed.py      the articulated-robot figures of a benchmark run on a posed split: joint
                  angle errors, link surfaces (``python -m plugins.benchmark.posed``)

It registers no stage: importing it registers, with the engine's ``section_application`` hook,
what ``python -m mrg_pipeline`` runs for a config with a ``benchmark:`` or ``compare:`` section.
The modules import the dataset and evaluation plugins on use, so listing stages stays light.
"""

from mrg_pipeline.registry import section_application


@section_application("benchmark")
def _benchmark(cfg, output_dir) -> float:
    from .benchmark import run_benchmark_cli

    return run_benchmark_cli(cfg, output_dir)


@section_application("compare", priority=1)  # a comparison's config holds the benchmark's section too
def _compare(cfg, output_dir) -> float:
    from .compare import run_compare_cli

    return run_compare_cli(cfg, output_dir)
