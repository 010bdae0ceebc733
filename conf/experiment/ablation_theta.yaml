# @package _global_
# Paper Table 10: the filter's similarity threshold theta from 0.4 to 0.9 on every test scene;
# the estimator runs once per scene, only filter_optimize onward re-runs per theta (cached).
#
#   python -m mrg_pipeline +experiment=ablation_theta
#   python -m mrg_pipeline +experiment=ablation_theta 'compare.rows={FPFH + sequential RANSAC: {method: sequential_ransac}}'
defaults:
  - _mrg_ablation
  - _self_

compare:
  rows:
    MRG: {method: mrg}
  thetas: [0.4, 0.5, 0.6, 0.7, 0.8, 0.9]
  theta_scenes: 1000000      # every scene of the split
