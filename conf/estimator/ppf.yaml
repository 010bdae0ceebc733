defaults:
  - ppf_schema
  - _self_
stage: ppf
inputs:
  correspondences: null
  source: preprocess.model_coarse
  target: preprocess.scene_coarse
