# @package _global_
# Paper Tables 3 and 4: the IFT's modules on and off, rows with the paper's IDs (Table 3:
# ID1 backbone, ID2 + RAM, ID3 + NMM, ID4 + RAM + NMM, ID5 + RAM + NMM + IHG = MRG), and the IFT
# itself (Table 4). RAM, NMM and the IFT switch the architecture, so every row trains its own
# network in the pipeline (the train_mrg node, conf/mrg_weights/train.yaml: the paper's architecture
# from random weights) with the row's switches, and mrg_matching runs with the same switches on the
# trained weights. IHG has no parameters and takes no part in training (the network's training
# forward returns before hypothesis generation), so ID4 is ID5's network with use_ihg=false: the
# two rows share one training (same train_mrg config, one cache entry). Without a neighbour mask
# (ID1, ID2) there is nothing to grow over and IHG is plain top-N_l whatever use_ihg says; the rows
# say use_ihg=false so that each is the paper's row as written. Four trainings (ID1, ID2, ID3,
# ID4/5) plus the no-IFT one, about 1.5 h each on a 2-core CPU; a killed run resumes the training
# it was in.
#
#   python -m mrg_pipeline +experiment=ablation_modules
#   python -m mrg_pipeline +experiment=ablation_modules mrg_weights.epochs=5 benchmark.max_scenes=6   # a quick look
defaults:
  - _mrg_ablation
  - _self_
  - override /mrg_weights: train

compare:
  rows:
    "ID1 backbone": {method: mrg, estimator: {use_ram: false, use_nmm: false, use_ihg: false},
                     nodes: {mrg_weights: {model: {use_ram: false, use_nmm: false}}}}
    "ID2 backbone + RAM": {method: mrg, estimator: {use_nmm: false, use_ihg: false},
                           nodes: {mrg_weights: {model: {use_nmm: false}}}}
    "ID3 backbone + NMM": {method: mrg, estimator: {use_ram: false, use_ihg: false},
                           nodes: {mrg_weights: {model: {use_ram: false}}}}
    "ID4 backbone + RAM + NMM": {method: mrg, estimator: {use_ihg: false}}
    "ID5 backbone + RAM + NMM + IHG (MRG)": {method: mrg, estimator: {use_ihg: true}}
    "Table 4: MRG without IFT": {method: mrg, estimator: {use_ift: false},
                                 nodes: {mrg_weights: {model: {use_ift: false}}}}
