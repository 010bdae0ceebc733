# ECC-style correspondence clustering (Tang & Zou 2022): distance-invariance compatibility, seeds by
# compatibility degree grown into near-cliques, one motion per cluster, merging of equal motions.
# Defaults tuned on the synthetic val split (6 scenes, 33 UR10 instances, FPFH correspondences) for the
# pipeline (estimator + filter_optimize, MF o2o):
#   max_seeds 1000 vs 300: filtered MR 79.7 vs 57.2 % (the weak instances of hard cells have
#     low-degree seeds) -> 1000. Scored on its own output (compare's "alone" rows) 300 seeds and
#     min_cluster_size 20 are best (alone MF 65.4; 8: 48.0, 16: 63.8): compare_methods.yaml sets those.
#   compat_factor 2 (x voxel): 1.5 and 3 both lower alone MF (41.7, 44.9 vs 48.0).
#   clique_ratio 0.5: 0.3 gives the same filtered MR (57.2 at 300 seeds) and, at min_cluster_size 16,
#     a lower alone MF (63.0 vs 63.8) -> 0.5.
defaults:
  - /schema/ecc@_here_
  - _self_
stage: ecc
inputs:
  correspondences: correspondences.correspondences
  source: preprocess.model_coarse
  target: preprocess.scene_coarse
compat_factor: 2.0
max_seeds: 1000
clique_ratio: 0.5
min_cluster_size: 8
