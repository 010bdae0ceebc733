# PointCLM-style (Yuan et al. 2022), learning-free; this config was `pointclm` before the learned
# conf/estimator/pointclm.yaml existed. The contrastive embedding is NOT used: spatial compatibility
# pruning, spectral clustering with the eigengap number of instances, a RANSAC per cluster.
# Defaults tuned on the synthetic val split (6 scenes, 33 UR10 instances, FPFH correspondences) for the
# pipeline (estimator + filter_optimize, MF o2o):
#   compat_factor 1.5 vs 2 vs 3 (x voxel): filtered MR 78.1 vs 74.7 %, alone MF 30.5 vs 23.0 vs 28.7 -> 1.5.
#   min_degree 6 (3: same, 10: alone MF +5 but fewer weak instances kept), max_clusters 24 (40: no gain,
#     twice the time), max_pruned 1500 (2500: no gain, twice the time).
#   min_inliers 6 for the filter; scored on its own output (compare's "alone" rows) 25 is best of
#     6/10/15/20/25 (alone MF 73.7): compare_methods.yaml sets that for those rows.
defaults:
  - /schema/spectral_compat@_here_
  - _self_
stage: spectral_compat
inputs:
  correspondences: correspondences.correspondences
  source: preprocess.model_coarse
  target: preprocess.scene_coarse
compat_factor: 1.5
min_degree: 6
max_clusters: 24
min_inliers: 6
