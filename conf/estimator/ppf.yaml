# Point pair feature voting with pose clustering (Drost et al. 2010), on the coarse clouds and their
# normals; it uses no correspondences (the port stays unwired, so the matching stage is not run for it).
# Defaults tuned on the synthetic val split for the pipeline (estimator + filter_optimize):
#   distance_step_factor 0.04 (x model diameter, 5.5 cm for a UR10): Drost's 0.05 loses most of a
#     thin arm's instances; a finer 0.03 recalls fewer at twice the time.
#   angle_bins 30 (Drost's 12 degrees): fewer or more bins recall fewer. reference_stride 5: a denser
#     stride votes twice as long for little recall.
#   min_votes 10: low, because the filter verifies every hypothesis; the "alone" rows of the
#     comparison score PPF's own output and need a stricter cut (compare_methods.yaml sets it).
defaults:
  - /schema/ppf@_here_
  - _self_
stage: ppf
inputs:
  correspondences: null
  model: preprocess.model_coarse
  scene: preprocess.scene_coarse
distance_step_factor: 0.04
angle_bins: 30
reference_stride: 5
min_votes: 10
