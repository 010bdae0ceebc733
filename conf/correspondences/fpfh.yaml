# Putative model-to-scene correspondences from FPFH descriptors (what learning-free estimators consume).
defaults:
  - fpfh_matching_schema
  - _self_
stage: fpfh_matching
inputs:
  source: preprocess.model_coarse
  target: preprocess.scene_coarse
