# Simulator world (MuJoCo MJCF + model STL) and a Foxglove scene.mcap of the result.
defaults:
  - /schema/export_sim@_here_
  - _self_
stage: export_sim
inputs:
  registrations: filter.registrations
  scene: input.scene
  model: input.model
  # The debugging view in scene.mcap: the matches the estimator worked from, as line lists
  # (label: correspondence_labels): MRG's dense matches by default, FPFH's putative ones under
  # +experiment=learning_free.
  correspondences: estimator.correspondences
  correspondence_model: preprocess.model_coarse
  correspondence_scene: preprocess.scene_coarse
correspondence_labels: [dense]
residual_distance: ${export.residual_distance}
