defaults:
  - ransacov_schema
  - _self_
stage: ransacov
inputs:
  correspondences: correspondences.correspondences
  source: preprocess.model_coarse
  target: preprocess.scene_coarse
