# Source node: a scan and a CAD model from files, or (both null) the built-in demo cell.
defaults:
  - load_inputs_schema
  - _self_
stage: load_inputs
scene: null
model: null
units: m
