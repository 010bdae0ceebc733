# The learned MRG matcher (plugins/mrg), the default estimator: the network gives one pose
# hypothesis per candidate instance, straight from the coarse clouds, so the default pipeline has
# no putative-correspondence node (conf/config.yaml); scene.mcap draws the network's matches.
# checkpoint: a file written by `python -m plugins.mrg.train` (its model.pt).
defaults:
  - /schema/mrg_matching@_here_
  - _self_
stage: mrg_matching
inputs:
  source: preprocess.model_coarse
  target: preprocess.scene_coarse
