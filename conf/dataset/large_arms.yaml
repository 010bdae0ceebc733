# Test: the training families' large arms (KUKA KR 16 to KR 210), fewer per cell.
# python -m plugins.dataset --preset large_arms        (plugins/dataset/SPLITS.md)
# python -m mrg_pipeline +experiment=benchmark +dataset@benchmark.dataset=large_arms
defaults:
  - _generality
  - _self_

seed: 208
robots: [kuka_kr16, kuka_kr120, kuka_kr150, kuka_kr210]
tiers:
  easy: {min_instances: 1, max_instances: 2}
  medium: {min_instances: 2, max_instances: 4}
  hard: {min_instances: 4, max_instances: 6}
n_scenes: 30
train_fraction: 0.0
val_fraction: 0.0
test_fraction: 1.0
splits: [test]
