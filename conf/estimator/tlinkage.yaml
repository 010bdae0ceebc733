# T-linkage (Magri & Fusiello 2014): preference vectors over locally sampled motions, Tanimoto linkage.
# Defaults tuned on the synthetic val split (FPFH correspondences) for the pipeline
# (estimator + filter_optimize):
#   tau_factor 0.5: as accurate after the filter as 1.0 and faster (votes cut at 5 tau = 2.5 voxels).
#   min_cluster_size 8: every cluster reaches the filter, which rejects the outlier ones. The
#     "alone" rows of the comparison score the estimator's own output and need larger clusters
#     (conf/experiment/compare_methods.yaml sets that).
#   num_hypotheses 6000: more raises the estimator's own recall, not the filtered one, at twice
#     the time.
defaults:
  - /schema/tlinkage@_here_
  - _self_
stage: tlinkage
inputs:
  correspondences: correspondences.correspondences
  model: preprocess.model_coarse
  scene: preprocess.scene_coarse
tau_factor: 0.5
cutoff_factor: 5.0
num_hypotheses: 6000
min_cluster_size: 8
