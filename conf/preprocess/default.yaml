defaults:
  - /schema/preprocess@_here_
  - _self_
stage: preprocess
inputs:
  scene: input.scene
  model: input.model
