# Source node: a scan and a CAD model from files, or (both null) the built-in demo cell.
defaults:
  - /schema/load_inputs@_here_
  - _self_
stage: load_inputs
scene: null
model: null
units: m
