# @package _global_
# Paper Tables 3 and 4: the IFT's modules (RAM, NMM) on and off, and the IFT itself. These switch
# the architecture, so every row trains its own network in the pipeline (the train_mrg node,
# conf/mrg_weights/train.yaml: the paper's architecture from random weights) with the row's switches, and
# mrg_matching runs with the same switches on the trained weights. Each trained network is a
# cached artefact: a second run, or the same row in another ablation, reuses it. Five trainings
# of about 1.5 h each on a 2-core CPU; a killed run resumes the training it was in.
#
#   python -m mrg_pipeline +experiment=ablation_modules
#   python -m mrg_pipeline +experiment=ablation_modules mrg_weights.epochs=5 benchmark.max_scenes=6   # a quick look
defaults:
  - _mrg_ablation
  - /mrg_weights: train
  - _self_

compare:
  rows:
    "RAM + NMM (MRG)": {method: mrg, estimator: {checkpoint: "", inputs: {weights: mrg_weights.weights}}}
    "NMM only": {method: mrg, estimator: {use_ram: false, checkpoint: "", inputs: {weights: mrg_weights.weights}},
                 nodes: {mrg_weights: {model: {use_ram: false}}}}
    "RAM only": {method: mrg, estimator: {use_nmm: false, checkpoint: "", inputs: {weights: mrg_weights.weights}},
                 nodes: {mrg_weights: {model: {use_nmm: false}}}}
    "neither": {method: mrg, estimator: {use_ram: false, use_nmm: false, checkpoint: "",
                                         inputs: {weights: mrg_weights.weights}},
                nodes: {mrg_weights: {model: {use_ram: false, use_nmm: false}}}}
    "no IFT": {method: mrg, estimator: {use_ift: false, checkpoint: "", inputs: {weights: mrg_weights.weights}},
               nodes: {mrg_weights: {model: {use_ift: false}}}}
