# Point pair feature voting with pose clustering (Drost et al. 2010), on the coarse clouds and their
# normals; it uses no correspondences (the port stays unwired, so the matching stage is not run for it).
# Defaults tuned on the synthetic val split (6 scenes, 33 UR10 instances) for the pipeline
# (estimator + filter_optimize, MF o2o):
#   distance_step_factor 0.04 (x model diameter, 5.5 cm for a UR10): alone MR 67.8 % vs 29.2 at Drost's 0.05
#     and 57.8 at 0.03 (at 2.3x the time); filtered MR 73.6 %.
#   angle_bins 30 (Drost's 12 degrees): 24 and 45 lower alone MR (66.4, 38.1).
#   reference_stride 5: 2 gains 1.6 points of alone MR at twice the voting time -> 5.
#   min_votes 10 for the filter; scored on its own output (compare's "alone" rows) 150 is best of
#     10/40/80/100/150/250 (alone MF 70.1): compare_methods.yaml sets that for those rows.
defaults:
  - /schema/ppf@_here_
  - _self_
stage: ppf
inputs:
  correspondences: null
  source: preprocess.model_coarse
  target: preprocess.scene_coarse
distance_step_factor: 0.04
angle_bins: 30
reference_stride: 5
min_votes: 10
