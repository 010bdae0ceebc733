# T-linkage (Magri & Fusiello 2014): preference vectors over locally sampled motions, Tanimoto linkage.
# Defaults tuned on the synthetic val split (6 scenes, 33 UR10 instances, FPFH correspondences) for the
# pipeline (estimator + filter_optimize, MF o2o):
#   tau_factor 0.5 vs 1.0: same filtered MF (88.7), 0.5 is faster -> 0.5 (votes cut at 5 tau = 2.5 voxels).
#   min_cluster_size 8: filtered MR 79.7 %; every cluster reaches the filter, which rejects the outlier ones.
#     Scored on its own output (compare's "alone" rows) T-linkage needs 20 (alone MF 55.4 vs 14.6 at 8):
#     conf/experiment/compare_methods.yaml sets that for those rows.
#   num_hypotheses 6000 vs 12000: alone MR 61 -> 65, filtered unchanged at twice the time -> 6000.
defaults:
  - /schema/tlinkage@_here_
  - _self_
stage: tlinkage
inputs:
  correspondences: correspondences.correspondences
  source: preprocess.model_coarse
  target: preprocess.scene_coarse
tau_factor: 0.5
cutoff_factor: 5.0
num_hypotheses: 6000
min_cluster_size: 8
