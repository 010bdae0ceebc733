# Test: the held-out families only (Kinova Jaco 2, the 3.3 m ABB arm, PUMA 560), rigid, training scanners; distractors from the training families.
# python -m plugins.dataset --preset unseen_family        (plugins/dataset/SPLITS.md)
# python -m mrg_pipeline +experiment=benchmark +dataset@benchmark.dataset=unseen_family
defaults:
  - _generality
  - _self_

seed: 202
robots: [kinova_jaco2, abb_irb_large, puma560]
n_scenes: 30
train_fraction: 0.0
val_fraction: 0.0
test_fraction: 1.0
splits: [test]
