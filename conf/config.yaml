# mrg-pipeline: one node per config group; each node names its stage and where its inputs come from.
# Override any field from the command line, e.g. `filter.theta=0.7 preprocess.voxel_size=0.04`.
defaults:
  - input: default
  - preprocess: default
  - correspondences: fpfh
  - estimator: sequential_ransac
  - filter: default
  - export: default
  - evaluate: default
  - sim: default
  - report: default
  - override hydra/launcher: joblib
  - _self_

# The nodes that run once per model when the run has several (input.model=[a.stl,b.stl]);
# export, sim, report and evaluate then gather every model's instances (mrg_pipeline/models.py).
per_model: [preprocess, correspondences, estimator, filter]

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
