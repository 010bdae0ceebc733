# @package _global_
# Adapt the shipped network to your robot (plugins/adapt): synthetic cells of the robot, a
# fine-tuning within a CPU budget (default 30 min on 2 cores; a killed run resumes), validation on
# cells it did not train on, and the network stored under the model file's content hash, where a
# later run of the same model (from the same directory) finds it:
#
#   python -m mrg_pipeline +experiment=adapt input.model=robot.stl
#   python -m mrg_pipeline input.scene=cell.e57 input.model=robot.stl        # uses the adapted network
#   python -m mrg_pipeline +experiment=adapt input.model=robot.urdf adapt.budget_minutes=60
#
# The run has no scan: input holds the model only (no node), the pipeline's other nodes are left out.
defaults:
  - /adapt: default
  - /adapt_store: default
  - override /input: null
  - override /preprocess: null
  - override /estimator: null
  - override /filter: null
  - override /export: null
  - override /evaluate: null
  - override /sim: null
  - override /report: null
  - override /articulate: null
  - _self_

input:
  model: null              # the robot: a mesh (STL, OBJ, PLY, GLB, OFF) or a URDF
  model_units: m
  urdf:
    package_paths: []
    joints: null

hydra:
  run:
    dir: runs/adapt/${now:%Y-%m-%d}/${now:%H-%M-%S}
