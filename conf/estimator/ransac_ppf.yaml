# @package _global_
# Two estimators, one set of hypotheses: sequential RANSAC on the FPFH correspondences
# (estimator_sac, as estimator=sequential_ransac) and PPF voting on the clouds (estimator_ppf, as
# estimator=ppf), joined by union_hypotheses in the `estimator` node that filter_optimize reads.
# They miss different robots (FPFH starves robots in clutter of correct matches; PPF votes on the
# clouds), and the filter verifies every hypothesis, so the union recalls more than either, at
# about twice the estimator time (the figures: docs/BENCHMARKS.md).
#
#   python -m mrg_pipeline estimator=ransac_ppf
defaults:
  - /estimator@estimator_sac: sequential_ransac
  - /estimator@estimator_ppf: ppf
  - _self_

estimator:
  stage: union_hypotheses
  inputs:
    hypotheses: [estimator_sac.hypotheses, estimator_ppf.hypotheses]
