# @package _global_
# The learned MRG matcher (plugins/mrg) in place of FPFH + an estimator: the network gives one pose
# hypothesis per candidate instance straight from the clouds, so there is no correspondences node
# and scene.mcap draws the network's dense matches. This is the default pipeline; the experiment
# stays so that `+experiment=mrg` keeps working and undoes an estimator/correspondences override
# made before it.
#
#   python -m mrg_pipeline +experiment=mrg mrg_weights.checkpoint=runs/mrg/train/model.pt
defaults:
  - override /estimator: mrg_ensemble
  - override /correspondences: null

sim:
  inputs:
    correspondences: estimator.correspondences
  correspondence_labels: [dense]
