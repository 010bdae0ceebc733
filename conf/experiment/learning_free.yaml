# @package _global_
# The learning-free path (the default before the trained MRG matcher beat it on the benchmark):
# FPFH putative correspondences, sequential RANSAC on them and PPF voting on the clouds, the union
# of their hypotheses to filter_optimize (conf/estimator/ransac_ppf.yaml); scene.mcap draws the
# FPFH matches. Needs no network: use it for objects far from what MRG was trained on, or to
# compare against it.
#
#   python -m mrg_pipeline +experiment=learning_free
#   python -m mrg_pipeline +experiment=learning_free estimator=ppf      # one learning-free estimator
defaults:
  - override /correspondences: fpfh
  - override /estimator: ransac_ppf

sim:
  inputs:
    correspondences: correspondences.correspondences
  correspondence_labels: [putative]
