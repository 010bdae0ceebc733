# @package _global_
# Paper Table 5: the geometric embedding in the RAM and in the neighbour mask module, each one of
# none / geo / gde / age. Architecture switches: each row needs a checkpoint trained with them:
#
#   python -m plugins.mrg.train out_dir=runs/mrg/ablations/emb_geo_geo model.embedding_nmm=geo
#   python -m plugins.mrg.train out_dir=runs/mrg/ablations/emb_none_age model.embedding_ram=none
#   python -m plugins.mrg.train out_dir=runs/mrg/ablations/emb_age_age model.embedding_ram=age
#   python -m mrg_pipeline +experiment=ablation_embedding
defaults:
  - _mrg_ablation
  - _self_

compare:
  rows:
    "GEO & AGE (MRG)": {method: mrg}
    "GEO & GEO": {method: mrg, estimator: {embedding_nmm: geo, checkpoint: runs/mrg/ablations/emb_geo_geo/model.pt}}
    "None & AGE": {method: mrg, estimator: {embedding_ram: none, checkpoint: runs/mrg/ablations/emb_none_age/model.pt}}
    "AGE & AGE": {method: mrg, estimator: {embedding_ram: age, checkpoint: runs/mrg/ablations/emb_age_age/model.pt}}
