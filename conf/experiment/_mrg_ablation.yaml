# @package _global_
# Shared by the ablation experiments (ablation_*.yaml): the benchmark (test split) with MRG as
# the estimator, one table row per setting, filter_optimize after it, no seed trials / theta sweep
# (ablation_theta has its own). A row is {method: <conf/estimator name>, estimator: {...}, filter: {...}}.
defaults:
  - benchmark
  - override /estimator: mrg
  - _self_

compare:
  variants: [filtered]
  trials: 0
  thetas: []
  not_implemented: {}
  plots: true
