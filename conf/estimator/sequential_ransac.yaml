defaults:
  - /schema/sequential_ransac@_here_
  - _self_
stage: sequential_ransac
inputs:
  correspondences: correspondences.correspondences
  model: preprocess.model_coarse
  scene: preprocess.scene_coarse
