# Source node: one pair of PointCLM's Scan2CAD benchmark (layout: plugins/dataset/scan2cad/layout.py), e.g.
#   python -m mrg_pipeline input=scan2cad_pair input.pair_file=/data/scan2cad_hard/data01746.npz \
#     evaluate.translation_threshold_m=0.1 filter.theta=0.7      # the paper's Scan2CAD settings
defaults:
  - /schema/load_scan2cad_pair@_here_
  - _self_
stage: load_scan2cad_pair
pair_file: ""
correspondences_file: ""   # optional, e.g. correspondence_topk_score_5cm.npy
pair_index: -1             # row in correspondences_file; -1: the number in pair_file's name
model_name: cad
model: ${.pair_file}       # what exports record as the model's file (the pair file holds it)
