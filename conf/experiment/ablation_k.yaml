# @package _global_
# Paper Table 6: the superpoint neighbourhood size k of the RAM, the neighbour mask and IHG. The
# paper trains one network per k: the "trained at k" rows do (the train_mrg node,
# conf/mrg_weights/train.yaml, with the row's k, which the matcher then takes as the network's own;
# the k=16 row's network is ablation_modules' ID5).
# The "shipped network" rows change k at inference only, on the shipped checkpoint (trained at
# k=16; their mrg_weights node is the checkpoint stage, conf/mrg_weights/default.yaml, in place of
# the training): an extra, not the paper's protocol. docs/ablations/ablation_k.md has each training's cost.
#
#   python -m mrg_pipeline +experiment=ablation_k
#   python -m mrg_pipeline +experiment=ablation_k 'compare.rows={k=8 shipped network: {method: mrg, estimator: {k: 8}, nodes: {mrg_weights: {stage: mrg_weights}}}}'
defaults:
  - _mrg_ablation
  - _self_
  - override /mrg_weights: train

compare:
  rows:
    "k=4 trained at k": {method: mrg, nodes: {mrg_weights: {model: {k: 4}}}}
    "k=8 trained at k": {method: mrg, nodes: {mrg_weights: {model: {k: 8}}}}
    "k=16 trained at k": {method: mrg, nodes: {mrg_weights: {model: {k: 16}}}}
    "k=32 trained at k": {method: mrg, nodes: {mrg_weights: {model: {k: 32}}}}
    "k=48 trained at k": {method: mrg, nodes: {mrg_weights: {model: {k: 48}}}}
    "k=64 trained at k": {method: mrg, nodes: {mrg_weights: {model: {k: 64}}}}
    "k=4 shipped network": {method: mrg, estimator: {k: 4}, nodes: {mrg_weights: {stage: mrg_weights}}}
    "k=8 shipped network": {method: mrg, estimator: {k: 8}, nodes: {mrg_weights: {stage: mrg_weights}}}
    "k=16 shipped network": {method: mrg, estimator: {k: 16}, nodes: {mrg_weights: {stage: mrg_weights}}}
    "k=32 shipped network": {method: mrg, estimator: {k: 32}, nodes: {mrg_weights: {stage: mrg_weights}}}
    "k=48 shipped network": {method: mrg, estimator: {k: 48}, nodes: {mrg_weights: {stage: mrg_weights}}}
    "k=64 shipped network": {method: mrg, estimator: {k: 64}, nodes: {mrg_weights: {stage: mrg_weights}}}
