# The paper's instance filtering and optimisation (Section 3.4): works on any estimator's hypotheses.
defaults:
  - /schema/filter_optimize@_here_
  - _self_
stage: filter_optimize
inputs:
  hypotheses: estimator.hypotheses
  model: preprocess.model_coarse
  scene: preprocess.scene_coarse
  model_fine: preprocess.model_fine
  scene_fine: preprocess.scene_fine
theta: 0.8
