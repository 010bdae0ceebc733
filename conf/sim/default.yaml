# Simulator world (MuJoCo MJCF + model STL) and a Foxglove scene.mcap of the result.
defaults:
  - export_sim_schema
  - _self_
stage: export_sim
inputs:
  registrations: filter.registrations
  scene: input.scene
  model: input.model
residual_distance: ${export.residual_distance}
