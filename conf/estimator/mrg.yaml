# The learned MRG matcher (plugins/mrg), the default estimator: the network gives one pose
# hypothesis per candidate instance, straight from the coarse clouds, so the default pipeline has
# no putative-correspondence node (conf/config.yaml); scene.mcap draws the network's matches.
# checkpoint: a file written by `python -m plugins.mrg.train` (its model.pt). By default the network
# `+experiment=adapt` stored for this model file's content (runs/adapted/<sha256>/model.pt, from the
# directory the run starts in), else the shipped one (plugins/mrg/weights.py adapted_checkpoint).
defaults:
  - /schema/mrg_matching@_here_
  - _self_
stage: mrg_matching
checkpoint: ${mrg_checkpoint:${oc.select:input.model,null}}
inputs:
  model: preprocess.model_coarse
  scene: preprocess.scene_coarse
