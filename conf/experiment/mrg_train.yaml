# @package _global_
# The MRG pipeline (as +experiment=mrg) with its network trained by the pipeline itself: the
# mrg_weights node is the train_mrg one (conf/mrg_weights/train.yaml) instead of the checkpoint
# file's (default.yaml), and feeds mrg_matching's weights port the same way. The trained weights
# are a cached artefact like any other: a second run, or a sweep over tau/theta/k, reuses them;
# `python -m mrg_pipeline.api` reads them (Run(dir).load("mrg_weights")).
#
#   python -m mrg_pipeline +experiment=mrg_train                     # about 1.5 h on a 2-core CPU
#   python -m mrg_pipeline +experiment=mrg_train mrg_weights.source=dataset mrg_weights.dataset_root=...
defaults:
  - mrg
  - _self_
  - override /estimator: mrg   # the trained network alone
  - override /mrg_weights: train
