# @package _global_
# Two estimators, one filter: sequential RANSAC on the FPFH correspondences and PPF voting on the
# clouds (conf/estimator/ppf.yaml's settings), their hypotheses joined (union_hypotheses) before
# filter_optimize, which verifies each.
#
#   python -m mrg_pipeline +experiment=ransac_ppf
#   python -m mrg_pipeline +experiment=[benchmark,ransac_ppf]
ppf_estimator:
  stage: ppf
  inputs:
    correspondences: null
    source: preprocess.model_coarse
    target: preprocess.scene_coarse
  distance_step_factor: 0.04
  angle_bins: 30
  reference_stride: 5
  min_votes: 10

hypotheses:
  stage: union_hypotheses
  inputs:
    hypotheses: [estimator.hypotheses, ppf_estimator.hypotheses]

filter:
  inputs:
    hypotheses: hypotheses.hypotheses

multi_model:
  per_model: [preprocess, correspondences, estimator, ppf_estimator, hypotheses, filter]
