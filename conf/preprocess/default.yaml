defaults:
  - preprocess_schema
  - _self_
stage: preprocess
inputs:
  scene: input.scene
  model: input.model
