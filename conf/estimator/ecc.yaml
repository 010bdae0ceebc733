# ECC-style correspondence clustering (Tang & Zou 2022): distance-invariance compatibility, seeds by
# compatibility degree grown into near-cliques, one motion per cluster, merging of equal motions.
# Defaults tuned on the synthetic val split (FPFH correspondences) for the pipeline
# (estimator + filter_optimize):
#   max_seeds 1000: the weak instances of hard cells grow from low-degree seeds, which fewer seeds
#     never reach. The "alone" rows of the comparison score the estimator's own output and want
#     fewer seeds and larger clusters (compare_methods.yaml sets those).
#   compat_factor 2 (x voxel): a tighter 1.5 and a looser 3 both score lower.
#   clique_ratio 0.5: a looser 0.3 gains nothing after the filter and loses precision alone.
defaults:
  - /schema/ecc@_here_
  - _self_
stage: ecc
inputs:
  correspondences: correspondences.correspondences
  model: preprocess.model_coarse
  scene: preprocess.scene_coarse
compat_factor: 2.0
max_seeds: 1000
clique_ratio: 0.5
min_cluster_size: 8
