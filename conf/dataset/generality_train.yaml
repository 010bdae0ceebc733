# Training and tuning data of the generality protocol: train (900 scenes) and val (100), every training-family arm, 0-0.8 rad joint spreads, every mount, the training scanners; no held-out family or scanner.
# python -m plugins.dataset --preset generality_train        (plugins/dataset/SPLITS.md)
# python -m mrg_pipeline +experiment=benchmark +dataset@benchmark.dataset=generality_train
defaults:
  - _generality
  - _self_

seed: 100
tier_cycle: [easy, medium, hard, occluded]
joint_spreads: [0.0, 0.0, 0.15, 0.35, 0.8]
n_scenes: 1000
train_fraction: 0.9
val_fraction: 0.1
test_fraction: 0.0
splits: [train, val]
