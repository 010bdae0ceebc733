# Test: every arm in its own joint configuration, +-0.8 rad about home (wrist joints twice that), base pose scored.
# python -m plugins.dataset --preset posed_large        (plugins/dataset/SPLITS.md)
# python -m mrg_pipeline +experiment=benchmark +dataset@benchmark.dataset=posed_large
defaults:
  - _generality
  - _self_

seed: 207
joint_spread_rad: 0.8
n_scenes: 30
train_fraction: 0.0
val_fraction: 0.0
test_fraction: 1.0
splits: [test]
