# The second shipped network, which the default estimator (conf/estimator/mrg_ensemble.yaml) runs
# beside mrg_weights': the first fine-tuned further on every train scene of the arm catalogue
# (docs/training/mrg_generality/README.md, run 8). Another file: `mrg_weights_catalogue.checkpoint=<file>`.
defaults:
  - /schema/mrg_weights@_here_
  - _self_
stage: mrg_weights
checkpoint: ${mrg_shipped_checkpoint:mrg_catalogue.pt}
