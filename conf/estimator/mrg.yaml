# The learned MRG matcher (plugins/mrg) with one network, the paper's method: the network gives one
# pose hypothesis per candidate instance, straight from the coarse clouds, so the pipeline has no
# putative-correspondence node (conf/config.yaml); scene.mcap draws the network's matches. The
# default estimator runs it with two networks (conf/estimator/mrg_ensemble.yaml); the ablations
# and the trainings run this one.
# Its network comes from the mrg_weights node this estimator brings along (conf/mrg_weights/
# default.yaml: the checkpoint file, `mrg_weights.checkpoint=<file>`; `mrg_weights=train` or an
# experiment's `override /mrg_weights: train` trains it in the pipeline instead).
defaults:
  - /schema/mrg_matching@_here_
  - /mrg_weights@_global_.mrg_weights: default
  - _self_
stage: mrg_matching
inputs:
  model: preprocess.model_coarse
  scene: preprocess.scene_coarse
  weights: mrg_weights.weights
