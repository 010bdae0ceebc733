defaults:
  - sequential_ransac_schema
  - _self_
stage: sequential_ransac
inputs:
  correspondences: correspondences.correspondences
  source: preprocess.model_coarse
  target: preprocess.scene_coarse
