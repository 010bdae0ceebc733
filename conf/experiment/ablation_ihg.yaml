# @package _global_
# Paper Table 7: instance hypothesis generation (Algorithm 1: top-N_l, region growing over the
# neighbour mask, unique, FPS) against plain top-N_l, same checkpoint (an inference-time switch).
# Algorithm 1 returns the plain top-N_l whenever the grown region holds fewer than N_l superpoints
# (its line "if len(L_Q) < N_l"): at the default N_l = 256 the robots of a cell rarely hold that
# many superpoints on the shipped network's 0.12 m superpoint grid, so IHG then changes nothing
# by construction. The N_l = 64 and 16 rows are seeds at which the region can reach N_l and IHG
# runs (scripts/ablation_hypotheses.py ihg counts how often it does; docs/ablations/ablation_ihg.md).
#
#   python -m mrg_pipeline +experiment=ablation_ihg
#   python -m mrg_pipeline +experiment=ablation_ihg benchmark.max_scenes=6
defaults:
  - _mrg_ablation
  - _self_

compare:
  rows:
    "MRG, IHG": {method: mrg, estimator: {use_ihg: true}}
    "MRG, top-N_l": {method: mrg, estimator: {use_ihg: false}}
    "MRG, IHG, N_l=64": {method: mrg, estimator: {use_ihg: true, num_correspondences: 64}}
    "MRG, top-N_l, N_l=64": {method: mrg, estimator: {use_ihg: false, num_correspondences: 64}}
    "MRG, IHG, N_l=16": {method: mrg, estimator: {use_ihg: true, num_correspondences: 16}}
    "MRG, top-N_l, N_l=16": {method: mrg, estimator: {use_ihg: false, num_correspondences: 16}}
