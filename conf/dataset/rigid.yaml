# Test: training-family arms at their home pose, training scanners (the reference the posed splits are compared with, tier by tier).
# python -m plugins.dataset --preset rigid        (plugins/dataset/SPLITS.md)
# python -m mrg_pipeline +experiment=benchmark +dataset@benchmark.dataset=rigid
defaults:
  - _generality
  - _self_

seed: 201
n_scenes: 30
train_fraction: 0.0
val_fraction: 0.0
test_fraction: 1.0
splits: [test]
