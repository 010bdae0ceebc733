defaults:
  - ecc_schema
  - _self_
stage: ecc
inputs:
  correspondences: correspondences.correspondences
  source: preprocess.model_coarse
  target: preprocess.scene_coarse
