# RansaCov (Magri & Fusiello 2016): greedy maximum coverage of the hypotheses' consensus sets.
# Defaults tuned on the synthetic val split (6 scenes, 33 UR10 instances, FPFH correspondences) for the
# pipeline (estimator + filter_optimize, MF o2o):
#   min_gain 10: filtered MR 78.1 %, MF 87.7 %; 6 adds chance motions (alone MR up 2 points, precision down).
#     Scored on its own output (compare's "alone" rows) 30 is best (alone MF 57.9; 20: 56.0, 40: 56.8,
#     10: 19.6): conf/experiment/compare_methods.yaml sets that for those rows.
#   num_hypotheses 10000 vs 20000: alone MR 60 -> 71 but filtered unchanged -> 10000 (half the time).
defaults:
  - /schema/ransacov@_here_
  - _self_
stage: ransacov
inputs:
  correspondences: correspondences.correspondences
  source: preprocess.model_coarse
  target: preprocess.scene_coarse
num_hypotheses: 10000
min_gain: 10
