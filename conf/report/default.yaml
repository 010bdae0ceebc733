# Pictures (top.png, perspective.png) and report.md; misses and false positives marked when ground truth is known.
defaults:
  - /schema/report@_here_
  - _self_
stage: report
inputs:
  registrations: filter.registrations
  scene: input.scene
  model: input.model
  ground_truth: input.ground_truth
  metrics: evaluate.metrics
