# Stores the adapted network as <store_dir>/<sha256 of the model file>/model.pt, where
# conf/mrg_weights/default.yaml's checkpoint resolver finds it for a later run of the same model content.
defaults:
  - /schema/store_adapted@_here_
  - _self_
stage: store_adapted
inputs:
  weights: adapt.weights
model: ${input.model}
store_dir: runs/adapted     # relative to the directory you run from (as the resolver reads it)
