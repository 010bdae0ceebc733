# RansaCov (Magri & Fusiello 2016): greedy maximum coverage of the hypotheses' consensus sets.
# Defaults tuned on the synthetic val split (FPFH correspondences) for the pipeline
# (estimator + filter_optimize):
#   min_gain 10: low enough to keep weak instances for the filter, which verifies them; lower
#     admits chance motions. The "alone" rows of the comparison score the estimator's own output
#     and need a stricter cut (conf/experiment/compare_methods.yaml sets it).
#   num_hypotheses 10000: more raises the estimator's own recall, not the filtered one, at twice
#     the time.
defaults:
  - /schema/ransacov@_here_
  - _self_
stage: ransacov
inputs:
  correspondences: correspondences.correspondences
  model: preprocess.model_coarse
  scene: preprocess.scene_coarse
num_hypotheses: 10000
min_gain: 10
