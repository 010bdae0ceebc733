# PointCLM-style (Yuan et al. 2022), learning-free; this config was `pointclm` before the learned
# conf/estimator/pointclm.yaml existed. The contrastive embedding is NOT used: spatial compatibility
# pruning, spectral clustering with the eigengap number of instances, a RANSAC per cluster.
# Defaults tuned on the synthetic val split (FPFH correspondences) for the pipeline
# (estimator + filter_optimize):
#   compat_factor 1.5 (x voxel): the best of 1.5 / 2 / 3, after the filter and alone.
#   min_degree 6 keeps weak instances for the filter; max_clusters 24 and max_pruned 1500: more
#     only costs time.
#   min_inliers 6: low, because the filter verifies every hypothesis; the "alone" rows of the
#     comparison score the estimator's own output and need a stricter cut (compare_methods.yaml).
defaults:
  - /schema/spectral_compat@_here_
  - _self_
stage: spectral_compat
inputs:
  correspondences: correspondences.correspondences
  model: preprocess.model_coarse
  scene: preprocess.scene_coarse
compat_factor: 1.5
min_degree: 6
max_clusters: 24
min_inliers: 6
