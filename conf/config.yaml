# mrg-pipeline: one node per config group; each node names its stage and where its inputs come from.
# Override any field from the command line, e.g. `filter.theta=0.7 preprocess.voxel_size=0.04`.
defaults:
  - input: default
  - preprocess: default
  # The learned MRG matcher: pose hypotheses straight from the clouds, from the two shipped
  # networks (conf/estimator/mrg_ensemble.yaml; one network: estimator=mrg), so no
  # putative-correspondence node. The learning-free path (FPFH, sequential RANSAC + PPF) is
  # `+experiment=learning_free`.
  - correspondences: null
  - estimator: mrg_ensemble
  - filter: default
  - export: default
  - evaluate: default
  - sim: default
  - report: default
  # after the nodes it rewires to read the articulated instances (conf/articulate/default.yaml)
  - articulate: default
  - override hydra/launcher: joblib
  - _self_

# A run with several models (input.model=[a.stl,b.stl], or input.demo.extra_robots=[...]):
# the per_model nodes run once per model, then one `gather` node joins every model's instances
# and whatever read `gather.replaces` reads it instead (mrg_pipeline/models.py).
multi_model:
  per_model: [preprocess, correspondences, estimator, filter]
  gather:
    name: instances
    replaces: filter.registrations
    node:
      stage: resolve_models
      inputs:
        registrations: filter.registrations
        model: preprocess.model_fine
        scene: preprocess.scene_fine

cache:
  dir: runs/cache        # relative to the directory you run from; share one across a cluster sweep
  enabled: true          # false: compute everything, store nothing
  refresh: false         # true: recompute every stage and overwrite its entry

progress: true           # progress bars (not part of any cache key)

hydra:
  run:
    dir: runs/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    dir: runs/multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}
  launcher:
    n_jobs: 2            # local parallel sweeps (hydra-joblib-launcher)
