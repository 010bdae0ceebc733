# CONSAC (Kluger et al. 2020): sequential multi-instance RANSAC whose minimal samples are drawn with a
# learned, state-conditioned sampling network (plugins/estimators/consac.py).
# Checkpoint: plugins/estimators/checkpoints/consac_ur10.pt, trained self-supervised (inlier-count reward)
# on the benchmark's UR10 train split (python -m plugins.estimators.train_consac; see
# plugins/estimators/checkpoints/README.md).
defaults:
  - /schema/consac@_here_
  - _self_
stage: consac
inputs:
  correspondences: correspondences.correspondences
  model: preprocess.model_coarse
  scene: preprocess.scene_coarse
