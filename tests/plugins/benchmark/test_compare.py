"""The method comparison: config plumbing, tables and plots, and a 2-scene end-to-end run that
reuses each scene's correspondences for every estimator."""

from __future__ import annotations

import dataclasses
import json

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf, open_dict

from plugins.benchmark.compare import (
    by_instances, compare_config, estimator_node, markdown_tables, method_config, run_comparison,
)
from mrg_pipeline.config import conf_dir, register_schemas
from mrg_pipeline.registry import REGISTRY, load_plugins

ALL_METHODS = ["sequential_ransac", "tlinkage", "ransacov", "ecc", "spectral_compat", "pointclm", "consac", "ppf"]


def _register():
    # The explicit registry makes register_schemas store every schema even if it already ran.
    load_plugins()
    register_schemas(REGISTRY)


def _compose(cache_dir, overrides=()):
    _register()
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        return compose("config", overrides=["+experiment=compare_methods", f"cache.dir={cache_dir}", "progress=false",
                                            *overrides])


def test_every_estimator_composes_through_its_config_group(tmp_path):
    _register()
    for method in ALL_METHODS:
        with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
            cfg = compose("config", overrides=["+experiment=learning_free", f"estimator={method}",
                                               f"cache.dir={tmp_path}"])
        assert cfg.estimator.stage == method and cfg.estimator.seed == 0


def test_rows_swap_only_the_estimator_and_the_filter(tmp_path):
    cfg = _compose(tmp_path)
    compare = compare_config(cfg.compare)
    assert compare.methods == ALL_METHODS and compare.variants == ["filtered", "alone"]
    assert compare.not_implemented == {}  # CONSAC and the learned PointCLM are estimators now
    filtered = method_config(cfg, compare, "ecc", "filtered", theta=0.6)
    alone = method_config(cfg, compare, "ecc", "alone", seed=3, max_scenes=2)
    for row in (filtered, alone):
        assert "compare" not in row
        for node in ("input", "preprocess", "correspondences", "evaluate"):
            assert OmegaConf.to_container(row[node]) == OmegaConf.to_container(cfg[node])
    assert filtered.estimator.stage == "ecc" and filtered.filter.stage == "filter_optimize"
    assert filtered.filter.theta == 0.6
    assert alone.filter.stage == "direct_registrations" and alone.estimator.seed == 3
    assert alone.benchmark.max_scenes == 2
    assert estimator_node("ppf")["inputs"]["correspondences"] is None
    with pytest.raises(ValueError, match="no estimator config 'nope'"):
        estimator_node("nope")
    with pytest.raises(ValueError, match="variants"):
        compare_config({"variants": ["raw"]})


def test_tables_and_instance_curves():
    document = {"scenes": [
        {"n_instances": 2, "recall_o2o": 1.0, "precision_o2o": 0.5},
        {"n_instances": 2, "recall_o2o": 0.5, "precision_o2o": 0.5},
        {"n_instances": 9, "recall_o2o": 0.0, "precision_o2o": 0.0},
    ]}
    curve = by_instances(document)
    assert curve[2] == {"n_scenes": 2, "MR": 0.75, "MP": 0.5, "MF": pytest.approx(0.6)}
    assert curve[9]["MF"] == 0.0
    row = {"method": "ecc", "variant": "alone", "MR": 0.5, "MP": 0.25, "MF": 1 / 3, "MR_pointclm": 0.5,
           "MP_pointclm": 0.3, "MF_pointclm": 0.4, "MF_strict": 0.2, "n_gt": 4, "n_pred": 8, "mean_re_deg": 1.0,
           "mean_te_m": 0.01, "seconds_per_scene": 12.0, "estimator_seconds": 0.5, "filter_seconds": None,
           "tiers": {"easy": {"MF": 0.5}}}
    compare = compare_config({"variants": ["alone"], "not_implemented": {"consac": "needs a learned sampler"},
                              "notes": {"ecc": "deterministic"}})
    text = markdown_tables([row], compare, [], [])
    assert "| ECC | 50.00 | 25.00 | 33.33 | 0.50 | 12.00 | deterministic |" in text
    assert "| CONSAC | not implemented |" in text


@pytest.mark.slow
def test_two_methods_on_two_scenes_share_the_correspondences(tmp_path):
    from plugins.dataset.synthetic.generate import tiny_dataset_config

    tiny = dataclasses.asdict(tiny_dataset_config(n_scenes=2))
    tiny["scanner"]["angular_step_deg"] = 0.5
    cfg = _compose(tmp_path / "cache", ["compare.methods=[ransacov,ecc]", "compare.trials=2", "compare.trial_scenes=1",
                                        "compare.thetas=[0.8]", "compare.theta_scenes=1"])
    with open_dict(cfg):
        cfg.benchmark.dataset = tiny
    document = run_comparison(cfg, tmp_path / "out")
    assert [(r["method"], r["variant"]) for r in document["rows"]] == [
        ("ransacov", "filtered"), ("ransacov", "alone"), ("ecc", "filtered"), ("ecc", "alone")]
    for row in document["rows"]:
        assert 0 <= row["MR"] <= 1 and row["estimator_seconds"] > 0
    # The first row computed every stage; later rows reuse input, preprocess and correspondences.
    runs = tmp_path / "out" / "runs"
    ecc = json.loads((runs / "ecc_filtered" / "benchmark.json").read_text())
    assert all(s["stages_ran"] == 4 for s in ecc["scenes"])  # estimator, filter, articulate, evaluate
    alone = json.loads((runs / "ecc_alone" / "benchmark.json").read_text())
    # estimator (its alone_overrides make it another config), direct_registrations, articulate, evaluate
    assert all(s["stages_ran"] == 4 for s in alone["scenes"])
    assert len(document["trials"]) == 2 and len(document["theta"]) == 2
    for name in ("compare.md", "compare.json", "fig11_instances_filtered.png", "fig11_instances_alone.png",
                 "fig12_trials.png", "table10_theta.png"):
        assert (tmp_path / "out" / name).stat().st_size > 0
    assert "| RansaCov + filter_optimize |" in (tmp_path / "out" / "compare.md").read_text()


def test_the_main_command_dispatches_compare_configs(tmp_path, monkeypatch):
    """`python -m mrg_pipeline +experiment=compare_methods` runs the comparison, not one pipeline."""
    import sys

    import plugins.benchmark.compare as compare_module
    from mrg_pipeline import cli

    seen = {}

    def fake_compare(cfg, output_dir):
        seen["methods"], seen["output_dir"] = list(cfg.compare.methods), output_dir
        return 0.5

    monkeypatch.setattr(compare_module, "run_compare_cli", fake_compare)
    monkeypatch.setattr(cli, "execute", lambda *a, **k: pytest.fail("ran a single pipeline"))
    monkeypatch.setattr(sys, "argv", ["mrg_pipeline", "+experiment=compare_methods", f"cache.dir={tmp_path / 'c'}",
                                      f"hydra.run.dir={tmp_path / 'run'}", "compare.methods=[ecc,ppf]"])
    cli.main()
    assert seen == {"methods": ["ecc", "ppf"], "output_dir": tmp_path / "run"}


@pytest.mark.parametrize("experiment, rows", [
    ("ablation_ihg", {"MRG, IHG": {"use_ihg": True}, "MRG, top-N_l": {"use_ihg": False},
                      "MRG, IHG, N_l=16": {"use_ihg": True, "num_correspondences": 16},
                      "MRG, top-N_l, N_l=16": {"use_ihg": False, "num_correspondences": 16}}),
    # trained at k: the matcher leaves k null, the trained network's own
    ("ablation_k", {**{f"k={k} trained at k": {"k": None} for k in (4, 8, 16, 32, 48, 64)},
                    **{f"k={k} shipped network": {"k": k} for k in (4, 8, 16, 32, 48, 64)}}),
    ("ablation_modules", {"ID3 backbone + NMM": {"use_ram": False, "use_ihg": False},
                          "ID4 backbone + RAM + NMM": {"use_ihg": False},
                          "ID5 backbone + RAM + NMM + IHG (MRG)": {"use_ihg": True},
                          "Table 4: MRG without IFT": {"use_ift": False}}),
    ("ablation_embedding", {"None & None": {"embedding_ram": "none", "embedding_nmm": "none"},
                            "GEO & GDE": {"embedding_ram": "geo", "embedding_nmm": "gde"},
                            "GDE & GDE": {"embedding_ram": "gde", "embedding_nmm": "gde"},
                            "None & AGE (extra)": {"embedding_ram": "none"}}),
])
def test_ablation_experiments_vary_the_mrg_estimator_per_row(tmp_path, experiment, rows):
    _register()
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        cfg = compose("config", overrides=[f"+experiment={experiment}", f"cache.dir={tmp_path}"])
    compare = compare_config(cfg.compare)
    assert set(rows) <= set(compare.rows) and compare.variants == ["filtered"] and compare.trials == 0
    for label, fields in rows.items():
        row_cfg = method_config(cfg, compare, label, "filtered")
        assert row_cfg.estimator.stage == "mrg_matching"
        for name, value in fields.items():
            assert row_cfg.estimator.get(name) == value  # a field the row leaves out: the schema default, null
        assert "compare" not in row_cfg and row_cfg.filter.stage == "filter_optimize"
    from mrg_pipeline.dag import build_pipeline

    assert "estimator" in build_pipeline(method_config(cfg, compare, next(iter(rows)), "filtered")).nodes


def test_ablation_rows_can_change_the_filter(tmp_path):
    _register()
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        cfg = compose("config", overrides=["+experiment=ablation_icp", f"cache.dir={tmp_path}"])
    compare = compare_config(cfg.compare)
    # Table 9 as the paper means it: the distance of the overlap / inlier filtering
    assert method_config(cfg, compare, "point-to-point", "filtered").filter.overlap_distance == "point"
    assert method_config(cfg, compare, "point-to-plane", "filtered").filter.overlap_distance == "plane"
    assert method_config(cfg, compare, "ICP point-to-point (extra)", "filtered").filter.icp == "point_to_point"
    assert method_config(cfg, compare, "no ICP (extra)", "filtered").filter.icp == "none"
    from mrg_pipeline.dag import build_pipeline

    assert build_pipeline(method_config(cfg, compare, "point-to-plane", "filtered")).nodes["filter"].config \
        .overlap_distance == "plane"
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        theta = compose("config", overrides=["+experiment=ablation_theta", f"cache.dir={tmp_path}"])
    assert list(compare_config(theta.compare).thetas) == [0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.99]
    with pytest.raises(ValueError, match=r"compare.rows.bad must be"):
        compare_config({"rows": {"bad": {"estimator": {"k": 4}}}})


def test_table6_rows_train_one_network_per_k_and_the_extras_use_the_shipped_one(tmp_path):
    _register()
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        cfg = compose("config", overrides=["+experiment=ablation_k", f"cache.dir={tmp_path}"])
    compare = compare_config(cfg.compare)
    from mrg_pipeline.dag import build_pipeline

    trained = {}
    for k in (4, 8, 16, 32, 48, 64):
        pipeline = build_pipeline(method_config(cfg, compare, f"k={k} trained at k", "filtered"))
        assert pipeline.nodes["estimator"].wiring["weights"] == [("mrg_weights", "weights")]
        assert pipeline.nodes["mrg_weights"].config.model.k == k and pipeline.nodes["estimator"].config.k is None
        trained[k] = json.dumps(pipeline.nodes["mrg_weights"].key_config(), sort_keys=True)
        shipped = build_pipeline(method_config(cfg, compare, f"k={k} shipped network", "filtered"))
        assert shipped.nodes["estimator"].wiring["weights"] == [("mrg_weights", "weights")]
        assert shipped.nodes["mrg_weights"].spec.name == "mrg_weights" and shipped.nodes["estimator"].config.k == k
    assert len(set(trained.values())) == 6


@pytest.mark.parametrize("experiment", ["ablation_modules", "ablation_embedding"])
def test_architecture_rows_train_their_own_network_with_the_rows_switches(tmp_path, experiment):
    _register()
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        cfg = compose("config", overrides=[f"+experiment={experiment}", f"cache.dir={tmp_path}"])
    compare = compare_config(cfg.compare)
    from mrg_pipeline.dag import build_pipeline

    weights_keys = {}
    for label in compare.rows:
        row_cfg = method_config(cfg, compare, label, "filtered")
        pipeline = build_pipeline(row_cfg)
        estimator, trainer = pipeline.nodes["estimator"], pipeline.nodes["mrg_weights"]
        assert trainer.spec.name == "train_mrg"
        assert estimator.wiring["weights"] == [("mrg_weights", "weights")]
        # the inputs stay as conf/estimator/mrg.yaml wires them, the weights port included
        assert estimator.wiring["model"] == ("preprocess", "model_coarse")
        for name in ("use_ift", "use_ram", "use_nmm", "embedding_ram", "embedding_nmm"):
            # null: the matcher takes the trained network's own switch
            assert getattr(estimator.config, name) in (None, getattr(trainer.config.model, name)), (label, name)
        weights_keys[label] = json.dumps(trainer.key_config(), sort_keys=True)
    if experiment == "ablation_modules":
        # IHG is an inference switch: the paper's ID4 (without IHG) and ID5 share one trained network
        assert weights_keys["ID4 backbone + RAM + NMM"] == weights_keys["ID5 backbone + RAM + NMM + IHG (MRG)"]
        assert len(set(weights_keys.values())) == len(compare.rows) - 1
    else:
        assert len(set(weights_keys.values())) == len(compare.rows)  # one trained network per row


def test_mrg_train_experiment_feeds_the_trained_weights_to_the_matcher(tmp_path):
    _register()
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        cfg = compose("config", overrides=["+experiment=mrg_train", f"cache.dir={tmp_path}"])
    from mrg_pipeline.dag import build_pipeline

    pipeline = build_pipeline(cfg)
    assert pipeline.nodes["mrg_weights"].spec.name == "train_mrg"
    assert pipeline.nodes["estimator"].wiring["weights"] == [("mrg_weights", "weights")]
    assert "correspondences" not in pipeline.nodes
    assert pipeline.nodes["mrg_weights"].config.epochs == 25
