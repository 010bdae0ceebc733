# Metrics against ground truth, when the scene has it (the demo does); empty otherwise.
defaults:
  - /schema/evaluate@_here_
  - _self_
stage: evaluate
inputs:
  registrations: filter.registrations
  ground_truth: input.ground_truth
  model: input.model
