defaults:
  - /schema/sequential_ransac@_here_
  - _self_
stage: sequential_ransac
inputs:
  correspondences: correspondences.correspondences
  source: preprocess.model_coarse
  target: preprocess.scene_coarse
