"""README "Writing a stage", walked: a new estimator in a package of its own, registered through the
entry-point group (what ``pip install`` of a package with ``[project.entry-points."mrg_pipeline.plugins"]``
writes), selected by a config file ``conf/estimator/<name>.yaml``, wired into the default pipeline
in place of MRG, type-checked by Hydra and run."""

from __future__ import annotations

import shutil
import textwrap

import numpy as np
import open3d as o3d
import pytest
import trimesh
from hydra import compose, initialize_config_dir

from mrg_pipeline.artefacts import InstanceHypotheses
from mrg_pipeline.cache import Cache
from mrg_pipeline.config import CONF_DIR_ENV, conf_dir, register_schemas
from mrg_pipeline.dag import build_pipeline
from mrg_pipeline.registry import REGISTRY, load_plugins
from mrg_pipeline.runner import run_pipeline

ESTIMATOR = textwrap.dedent('''
    """A throwaway estimator: one hypothesis, the model's centroid moved onto the scene's."""
    from dataclasses import dataclass

    import numpy as np

    from mrg_pipeline.artefacts import InstanceHypotheses, PointCloud
    from mrg_pipeline.registry import stage


    @dataclass
    class CentroidConfig:
        lift: float = 0.0      # metres added to the hypothesis' height


    @stage("centroid_estimator", version="1", inputs={"model": PointCloud, "scene": PointCloud},
           outputs={"hypotheses": InstanceHypotheses}, config=CentroidConfig)
    def centroid_estimator(config: CentroidConfig, model: PointCloud, scene: PointCloud) -> dict:
        """One hypothesis: the model's centroid on the scene's, unrotated."""
        transform = np.eye(4)
        transform[:3, 3] = scene.points.mean(axis=0) - model.points.mean(axis=0) + [0.0, 0.0, config.lift]
        return {"hypotheses": InstanceHypotheses(transform[None], [1.0], [len(scene)])}
''')

ESTIMATOR_CONFIG = textwrap.dedent('''
    defaults:
      - /schema/centroid_estimator@_here_
      - _self_
    stage: centroid_estimator
    inputs:
      model: preprocess.model_coarse
      scene: preprocess.scene_coarse
''')


def _package(site) -> None:
    """Step 1 and 2 of the walk: the stage's module, and its entry point (a dist-info on sys.path,
    as an installed package has)."""
    (site / "walk_estimator").mkdir(parents=True)
    (site / "walk_estimator" / "__init__.py").write_text("")
    (site / "walk_estimator" / "centroid.py").write_text(ESTIMATOR)
    info = site / "walk_estimator-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: walk-estimator\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[mrg_pipeline.plugins]\nwalk = walk_estimator.centroid\n")


def test_a_new_estimator_as_the_readme_walks_it(tmp_path, monkeypatch, toy_mesh, toy_scene):
    site, conf = tmp_path / "site", tmp_path / "conf"
    _package(site)
    shutil.copytree(conf_dir(), conf)
    (conf / "estimator" / "centroid.yaml").write_text(ESTIMATOR_CONFIG)          # step 3: its config file
    monkeypatch.syspath_prepend(str(site))
    monkeypatch.setenv(CONF_DIR_ENV, str(conf))
    # The global registry gets the throwaway stage; give it back as it was afterwards.
    monkeypatch.setattr(REGISTRY, "_stages", {name: dict(v) for name, v in REGISTRY._stages.items()})

    registry = load_plugins(force=True)
    assert registry.get("centroid_estimator").func.__module__ == "walk_estimator.centroid"
    register_schemas(registry)

    scene_file, model_file = tmp_path / "scan.ply", tmp_path / "robot.stl"
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(toy_scene.points.astype(float) + toy_scene.origin))
    o3d.io.write_point_cloud(str(scene_file), cloud)
    trimesh.Trimesh(toy_mesh.vertices, toy_mesh.faces, process=False).export(model_file)
    # sim draws estimator.correspondences (MRG's matches) by default; this estimator has none.
    overrides = ["estimator=centroid", "estimator.lift=0.25", "sim.inputs.correspondences=null",
                 f"input.scene={scene_file}", f"input.model={model_file}", f"cache.dir={tmp_path / 'cache'}",
                 "progress=false"]
    with initialize_config_dir(config_dir=str(conf), version_base="1.3"):
        cfg = compose("config", overrides=overrides)
        with pytest.raises(Exception, match="lift"):  # Hydra checks the new config's fields like any other's
            compose("config", overrides=[*overrides[:1], "estimator.lift=high"])

    pipeline = build_pipeline(cfg)  # the whole default DAG validates with the new node in it
    assert pipeline.nodes["estimator"].spec.name == "centroid_estimator"
    assert pipeline.nodes["filter"].wiring["hypotheses"] == ("estimator", "hypotheses")
    outputs = run_pipeline(pipeline, Cache(tmp_path / "cache"), requested=["estimator"], progress=False).outputs
    hypotheses = outputs["estimator"]["hypotheses"]
    assert isinstance(hypotheses, InstanceHypotheses) and len(hypotheses) == 1
    scene_coarse, model_coarse = outputs["preprocess"]["scene_coarse"], outputs["preprocess"]["model_coarse"]
    expected = scene_coarse.points.mean(axis=0) - model_coarse.points.mean(axis=0) + [0.0, 0.0, 0.25]
    assert np.allclose(hypotheses.transforms[0, :3, 3], expected)
