"""MRG inference time (on demand: ``pytest tests/benchmarks/test_bench_mrg.py --benchmarks -s``).

The ``mrg_matching`` stage at its default settings (the shipped checkpoint) on the default demo
cell (seed 0, four UR10s; a larger scan than any of the benchmark's test scenes), after the
pipeline's own ``preprocess``: the workload of issue 4 (target 2 s per scene on the 2-core CPU).
Parametrised by torch threads (0 = auto, the default: the CPUs other processes leave idle) and
the transformer blocks' precision (auto, the default, is bfloat16 on a CPU with native bfloat16).
The model is loaded, and one scene run, before timing, so rounds measure inference alone. ``extra_info["parts"]`` splits one run into input
building, backbone, transformer, IHG and fine matching. Figures go to docs/BENCHMARKS.md
("MRG inference time").
"""

from __future__ import annotations

import os
import time

import pytest


@pytest.fixture(scope="module")
def demo_clouds():
    from mrg_pipeline.artefacts import PointCloud, TriangleMesh
    from plugins.preprocess.preprocess import PreprocessConfig, preprocess
    from plugins.synth.demo import DemoConfig, make_demo_scene

    cell = make_demo_scene(DemoConfig())
    out = preprocess(PreprocessConfig(), scene=PointCloud(cell.scene_points, labels=cell.scene_labels),
                     model=TriangleMesh(cell.model_vertices, cell.model_faces, name=cell.robot_name))
    return out["model_coarse"], out["scene_coarse"]


def _parts(config, model, scene) -> dict:
    """Seconds of each part of one forward (the stage's steps, run one by one)."""
    import torch

    from plugins.mrg.data import build_inputs
    from plugins.mrg.ihg import generate_hypotheses
    from plugins.mrg.matching import inference_config
    from plugins.mrg.checkpoint_io import DEFAULT_CHECKPOINT, load_model

    from plugins.mrg.runtime import resolve_precision, resolve_threads

    network, trained = load_model(DEFAULT_CHECKPOINT, precision=resolve_precision(config.precision))
    cfg = inference_config(trained, config)
    seconds = {}
    threads = torch.get_num_threads()
    torch.set_num_threads(resolve_threads(config.threads))
    try:
        start = time.perf_counter()
        batch = build_inputs(model.points, scene.points, cfg, workers=config.workers)
        seconds["inputs"] = time.perf_counter() - start
        model_side, scene_side, lengths = batch["model"], batch["scene"], batch["backbone"]["lengths"]
        with torch.inference_mode():
            start = time.perf_counter()
            coarse, fine = network.backbone(batch["backbone"])
            seconds["backbone"] = time.perf_counter() - start
            n_coarse, n_fine = int(lengths[cfg.coarse_level, 0]), int(lengths[0, 0])
            start = time.perf_counter()
            out = network.transformer(coarse[:n_coarse], coarse[n_coarse:], model_side, scene_side, cfg.tau)
            seconds["transformer"] = time.perf_counter() - start
            start = time.perf_counter()
            seeds = generate_hypotheses(out["model_feats_coarse"], out["scene_feats_coarse"], scene_side["coarse_points"],
                                        scene_side["knn"], out["mask"], cfg.num_correspondences, cfg.use_ihg,
                                        cfg.grow_fraction)
            seconds["ihg"] = time.perf_counter() - start
            start = time.perf_counter()
            matched = network.fine_matching.match(seeds["model"], seeds["scene"], fine[:n_fine], fine[n_fine:],
                                                  model_side, scene_side, out["mask"], cfg)
            network.fine_matching.hypotheses(matched, model_side, scene_side, cfg)
            seconds["fine_matching"] = time.perf_counter() - start
    finally:
        torch.set_num_threads(threads)
    sizes = {"fine": [int(n) for n in lengths[0]], "superpoints": [int(n) for n in lengths[cfg.coarse_level]]}
    return {"seconds": {name: round(value, 3) for name, value in seconds.items()}, "points": sizes}


@pytest.mark.parametrize("precision", ["float32", "bfloat16"])
@pytest.mark.parametrize("threads", [0, 1, 2])
def test_mrg_matching_demo_cell(benchmark, demo_clouds, threads, precision):
    """threads 0 (auto) is the default; a fixed 2 is faster only on an otherwise idle machine."""
    from plugins.mrg.checkpoint_io import DEFAULT_CHECKPOINT, weights_from_checkpoint
    from plugins.mrg.matching import mrg_matching, MRGMatchingConfig
    from plugins.mrg.runtime import resolve_threads

    model, scene = demo_clouds
    config = MRGMatchingConfig(threads=threads, precision=precision)
    weights = weights_from_checkpoint(DEFAULT_CHECKPOINT)
    mrg_matching(config, model=model, scene=scene, weights=weights)  # builds the network once (cached per process)
    result = benchmark.pedantic(lambda: mrg_matching(config, model=model, scene=scene, weights=weights),
                                rounds=3, iterations=1)
    assert len(result["hypotheses"]) > 0
    benchmark.extra_info["threads_used"] = resolve_threads(threads)
    benchmark.extra_info["parts"] = _parts(config, model, scene)
    benchmark.extra_info["load_average"] = [round(value, 2) for value in os.getloadavg()]
    print("MRG", benchmark.extra_info)


@pytest.mark.parametrize("networks", ["mrg_default.pt", "mrg_default.pt+mrg_catalogue.pt"])
def test_mrg_matching_one_or_both_shipped_networks(benchmark, demo_clouds, networks):
    """The default estimator runs both shipped networks (conf/estimator/mrg_ensemble.yaml); one
    thread, float32, so the two rows compare on a loaded machine too."""
    from pathlib import Path

    from plugins.mrg.checkpoint_io import SHIPPED_DIR, weights_from_checkpoint
    from plugins.mrg.matching import mrg_matching, MRGMatchingConfig

    model, scene = demo_clouds
    config = MRGMatchingConfig(threads=1, precision="float32")
    weights = [weights_from_checkpoint(str(Path(SHIPPED_DIR) / name)) for name in networks.split("+")]
    mrg_matching(config, model=model, scene=scene, weights=weights)  # builds the networks once
    result = benchmark.pedantic(lambda: mrg_matching(config, model=model, scene=scene, weights=weights),
                                rounds=3, iterations=1)
    assert len(result["hypotheses"]) > 0
    benchmark.extra_info["hypotheses"] = len(result["hypotheses"])
    benchmark.extra_info["load_average"] = [round(value, 2) for value in os.getloadavg()]
