# @package _global_
# Paper Table 6: the superpoint neighbourhood size k of the RAM, the neighbour mask and IHG, at
# inference on the default checkpoint (trained with k=16; the paper retrains per k: pass
# estimator.checkpoint per row to do the same).
#
#   python -m mrg_pipeline +experiment=ablation_k
defaults:
  - _mrg_ablation
  - _self_

compare:
  rows:
    "k=4": {method: mrg, estimator: {k: 4}}
    "k=8": {method: mrg, estimator: {k: 8}}
    "k=16": {method: mrg, estimator: {k: 16}}
    "k=32": {method: mrg, estimator: {k: 32}}
    "k=48": {method: mrg, estimator: {k: 48}}
    "k=64": {method: mrg, estimator: {k: 64}}
