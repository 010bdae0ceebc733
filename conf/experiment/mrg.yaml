# @package _global_
# The learned MRG matcher (plugins/mrg) in place of FPFH + an estimator: the network gives one pose
# hypothesis per candidate instance straight from the coarse clouds, so the correspondences node
# is dropped and scene.mcap draws the network's dense matches instead.
#
#   python -m mrg_pipeline +experiment=mrg estimator.checkpoint=runs/mrg/train/model.pt
defaults:
  - override /estimator: mrg
  - override /correspondences: null

sim:
  inputs:
    correspondences: estimator.correspondences
  correspondence_labels: [dense]
