# PointCLM (Yuan et al. 2022) with its learned contrastive embedding: pruning by embedding similarity and
# spatial compatibility, eigengap spectral clustering, a RANSAC per cluster (plugins/estimators/pointclm.py).
# Checkpoint: plugins/estimators/checkpoints/pointclm_ur10.pt, trained on the benchmark's UR10 train split
# (python -m plugins.estimators.train_pointclm; see plugins/estimators/checkpoints/README.md).
# The learning-free variant (compatibility only) is conf/estimator/spectral_compat.yaml.
defaults:
  - /schema/pointclm@_here_
  - _self_
stage: pointclm
inputs:
  correspondences: correspondences.correspondences
  model: preprocess.model_coarse
  scene: preprocess.scene_coarse
