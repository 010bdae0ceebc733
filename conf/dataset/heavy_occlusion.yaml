# Test: robots behind welding screens among dense clutter, one station (the occluded tier only).
# python -m plugins.dataset --preset heavy_occlusion        (plugins/dataset/SPLITS.md)
# python -m mrg_pipeline +experiment=benchmark +dataset@benchmark.dataset=heavy_occlusion
defaults:
  - _generality
  - _self_

seed: 204
tier_cycle: [occluded]
n_scenes: 30
train_fraction: 0.0
val_fraction: 0.0
test_fraction: 1.0
splits: [test]
