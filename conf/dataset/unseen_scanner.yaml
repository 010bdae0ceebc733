# Test: training-family arms, rigid, scanned by the held-out scanner (every setting outside the training ranges): coarse, noisy, misregistered, 2 cm exports.
# python -m plugins.dataset --preset unseen_scanner        (plugins/dataset/SPLITS.md)
# python -m mrg_pipeline +experiment=benchmark +dataset@benchmark.dataset=unseen_scanner
defaults:
  - _generality
  - _self_

seed: 203
scanner_variation:
  angular_step_deg: [0.32, 0.4]
  range_noise_sigma_m: [0.006, 0.008]
  registration_sigma_m: [0.004, 0.008]
  registration_sigma_deg: [0.07, 0.12]
  mixed_pixel_probability: [0.6, 0.8]
  export_voxel_m: [0.02]
n_scenes: 30
train_fraction: 0.0
val_fraction: 0.0
test_fraction: 1.0
splits: [test]
