# The default estimator: the MRG matcher (as estimator=mrg) with two networks, the shipped one
# (mrg_weights: the checkpoint file, or the network `+experiment=adapt` stored for this model) and
# the shipped catalogue fine-tune (mrg_weights_catalogue, conf/mrg_weights/catalogue.yaml). Each
# network proposes its own best hypotheses and the filter verifies every one: the two networks miss
# different robots (unseen arms, posed arms, single stations), and together they find more than
# either, at twice the network's time (the figures: docs/BENCHMARKS.md). One network, the paper's
# method and what the ablations and trainings run: estimator=mrg.
# Each network also runs with the model upside down (orientations: inverted): robots hung from a
# ceiling or gantry are found, and the UR10 val splits find the same robots (docs/BENCHMARKS.md); a model file
# whose up axis is not +z, or robots on walls: estimator.orientations=axes.
#
#   python -m mrg_pipeline estimator=mrg                                  # the first network alone
#   python -m mrg_pipeline mrg_weights.checkpoint=runs/mrg/train/model.pt  # yours beside the catalogue one
defaults:
  - /schema/mrg_matching@_here_
  - /mrg_weights@_global_.mrg_weights: default
  - /mrg_weights@_global_.mrg_weights_catalogue: catalogue
  - _self_
stage: mrg_matching
inputs:
  model: preprocess.model_coarse
  scene: preprocess.scene_coarse
  weights: [mrg_weights.weights, mrg_weights_catalogue.weights]
orientations: inverted
