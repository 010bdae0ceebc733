# @package _global_
# The MRG pipeline (as +experiment=mrg) with its network trained by the pipeline itself: the
# train_mrg node (conf/mrg_weights/train.yaml) feeds mrg_matching's weights port. The trained
# weights are a cached artefact like any other: a second run, or a sweep over tau/theta/k, reuses
# them; `python -m mrg_pipeline.api` reads them (Run(dir).load("mrg_weights")).
#
#   python -m mrg_pipeline +experiment=mrg_train                     # about 1.5 h on a 2-core CPU
#   python -m mrg_pipeline +experiment=mrg_train mrg_weights.source=dataset mrg_weights.dataset_root=...
defaults:
  - mrg
  - /mrg_weights: train
  - _self_

estimator:
  checkpoint: ""          # the weights come from the mrg_weights node
  inputs:
    weights: mrg_weights.weights
