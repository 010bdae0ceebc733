# @package _global_
# Paper Table 10: the filter's similarity threshold theta from 0.4 to 0.9 on every test scene, and
# 0.99 beyond the paper's range; the estimator runs once per scene, only filter_optimize onward
# re-runs per theta (cached). Two robots of a cell stand more than a model diameter r apart, so
# their sim = 1 - ADD / r is below 0 and no theta in (0, 1] merges them: theta only decides how
# many near-copies of one robot's pose the filter refines before the second suppression merges
# what refinement brought together. scripts/ablation_hypotheses.py theta measures that
# (docs/ablations/ablation_theta.md).
#
#   python -m mrg_pipeline +experiment=ablation_theta
#   python -m mrg_pipeline +experiment=ablation_theta 'compare.rows={FPFH + sequential RANSAC: {method: sequential_ransac}}'
defaults:
  - _mrg_ablation
  - _self_

compare:
  rows:
    MRG: {method: mrg}
  thetas: [0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.99]
  theta_scenes: 1000000      # every scene of the split
