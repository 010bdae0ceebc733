# @package _global_
# Paper Table 5: the geometric embedding of the RAM and of the neighbour mask module, "RAM & NMM",
# each one of none / geo / gde / age, the paper's eight rows (GEO & AGE is MRG) plus None & AGE.
# Architecture switches: every row trains its own network in the pipeline (the train_mrg node,
# conf/mrg_weights/train.yaml), cached like any artefact (the GEO & AGE network is the one
# ablation_modules trains for ID4/ID5). docs/ablations/ablation_embedding.md has each training's
# cost.
#
#   python -m mrg_pipeline +experiment=ablation_embedding
defaults:
  - _mrg_ablation
  - _self_
  - override /mrg_weights: train

compare:
  rows:
    "None & None": {method: mrg, estimator: {embedding_ram: none, embedding_nmm: none},
                    nodes: {mrg_weights: {model: {embedding_ram: none, embedding_nmm: none}}}}
    "GEO & None": {method: mrg, estimator: {embedding_ram: geo, embedding_nmm: none},
                   nodes: {mrg_weights: {model: {embedding_ram: geo, embedding_nmm: none}}}}
    "GEO & GEO": {method: mrg, estimator: {embedding_ram: geo, embedding_nmm: geo},
                  nodes: {mrg_weights: {model: {embedding_ram: geo, embedding_nmm: geo}}}}
    "GEO & GDE": {method: mrg, estimator: {embedding_ram: geo, embedding_nmm: gde},
                  nodes: {mrg_weights: {model: {embedding_ram: geo, embedding_nmm: gde}}}}
    "GDE & GDE": {method: mrg, estimator: {embedding_ram: gde, embedding_nmm: gde},
                  nodes: {mrg_weights: {model: {embedding_ram: gde, embedding_nmm: gde}}}}
    "GDE & AGE": {method: mrg, estimator: {embedding_ram: gde, embedding_nmm: age},
                  nodes: {mrg_weights: {model: {embedding_ram: gde, embedding_nmm: age}}}}
    "AGE & AGE": {method: mrg, estimator: {embedding_ram: age, embedding_nmm: age},
                  nodes: {mrg_weights: {model: {embedding_ram: age, embedding_nmm: age}}}}
    "GEO & AGE (MRG)": {method: mrg, estimator: {embedding_ram: geo, embedding_nmm: age},
                        nodes: {mrg_weights: {model: {embedding_ram: geo, embedding_nmm: age}}}}
    "None & AGE (extra)": {method: mrg, estimator: {embedding_ram: none, embedding_nmm: age},
                           nodes: {mrg_weights: {model: {embedding_ram: none, embedding_nmm: age}}}}
