# Putative model-to-scene correspondences from FPFH descriptors (what learning-free estimators consume).
defaults:
  - /schema/fpfh_matching@_here_
  - _self_
stage: fpfh_matching
inputs:
  source: preprocess.model_coarse
  target: preprocess.scene_coarse
