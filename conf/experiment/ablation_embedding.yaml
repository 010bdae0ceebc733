# @package _global_
# Paper Table 5: the geometric embedding in the RAM and in the neighbour mask module, each one of
# none / geo / gde / age. Architecture switches: every row trains its own network in the pipeline
# (the train_mrg node, conf/mrg_weights/train.yaml), cached like any artefact (the default row's
# network is the one ablation_modules trains for its first row). About 1.5 h of training per row
# on a 2-core CPU.
#
#   python -m mrg_pipeline +experiment=ablation_embedding
defaults:
  - _mrg_ablation
  - /mrg_weights: train
  - _self_

compare:
  rows:
    "GEO & AGE (MRG)": {method: mrg, estimator: {checkpoint: "", inputs: {weights: mrg_weights.weights}}}
    "GEO & GEO": {method: mrg, estimator: {embedding_nmm: geo, checkpoint: "", inputs: {weights: mrg_weights.weights}},
                  nodes: {mrg_weights: {model: {embedding_nmm: geo}}}}
    "None & AGE": {method: mrg, estimator: {embedding_ram: none, checkpoint: "", inputs: {weights: mrg_weights.weights}},
                   nodes: {mrg_weights: {model: {embedding_ram: none}}}}
    "AGE & AGE": {method: mrg, estimator: {embedding_ram: age, checkpoint: "", inputs: {weights: mrg_weights.weights}},
                  nodes: {mrg_weights: {model: {embedding_ram: age}}}}
