# The learned MRG matcher (plugins/mrg): the network gives one pose hypothesis per candidate
# instance, straight from the coarse clouds, so it needs no putative correspondences: run it with
# the FPFH node removed and scene.mcap drawing its matches: `python -m mrg_pipeline +experiment=mrg`.
# checkpoint: a file written by `python -m plugins.mrg.train` (its model.pt).
defaults:
  - mrg_matching_schema
  - _self_
stage: mrg_matching
inputs:
  source: preprocess.model_coarse
  target: preprocess.scene_coarse
