# @package _global_
# Paper Table 7: instance hypothesis generation (Algorithm 1: top-N_l, region growing over the
# neighbour mask, unique, FPS) against plain top-N_l, same checkpoint (an inference-time switch).
#
#   python -m mrg_pipeline +experiment=ablation_ihg
#   python -m mrg_pipeline +experiment=ablation_ihg benchmark.max_scenes=6
defaults:
  - _mrg_ablation
  - _self_

compare:
  rows:
    "MRG, IHG": {method: mrg, estimator: {use_ihg: true}}
    "MRG, top-N_l": {method: mrg, estimator: {use_ihg: false}}
