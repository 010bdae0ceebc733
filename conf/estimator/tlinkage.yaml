defaults:
  - tlinkage_schema
  - _self_
stage: tlinkage
inputs:
  correspondences: correspondences.correspondences
  source: preprocess.model_coarse
  target: preprocess.scene_coarse
