# Putative model-to-scene correspondences from FPFH descriptors (what learning-free estimators consume).
defaults:
  - /schema/fpfh_matching@_here_
  - _self_
stage: fpfh_matching
inputs:
  model: preprocess.model_coarse
  scene: preprocess.scene_coarse
