defaults:
  - pointclm_schema
  - _self_
stage: pointclm
inputs:
  correspondences: correspondences.correspondences
  source: preprocess.model_coarse
  target: preprocess.scene_coarse
