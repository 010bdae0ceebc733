# @package _global_
# The benchmark: the configured pipeline over every scene of a synthetic test split, MR/MP/MF per
# difficulty tier and overall, seconds per scene; writes benchmark.json and benchmark.md.
#
#   python -m mrg_pipeline +experiment=benchmark                         # 20 test scenes of 100
#   python -m mrg_pipeline +experiment=benchmark benchmark.max_scenes=6 filter.theta=0.7
#   python -m mrg_pipeline +experiment=benchmark benchmark.dataset.n_scenes=500   # 100 test scenes
#   python -m mrg_pipeline +experiment=benchmark input=scan2cad_pair benchmark.scan2cad.root=/data/scan2cad_hard \
#       evaluate.translation_threshold_m=0.1 filter.theta=0.7            # PointCLM's Scan2CAD files
#
# The split is generated once under <cache dir>/dataset/<key>/ (key: the dataset settings and the
# generator's code) and reused; every stage of every scene is cached as in a single run.
defaults:
  - override /input: dataset_scene

benchmark:
  split: test
  max_scenes: 0            # 0: every scene of the split; N: its first N (the tiers alternate, so still stratified)
  tiers: []                # e.g. [hard]; empty: every tier
  input_node: input
  continue_on_error: false # true: a scene whose stage fails counts as "no predictions"
  # Synthetic dataset (plugins/dataset/FORMAT.md; every field of DatasetConfig can be set here).
  # Only the benchmark's split is generated; the 70/10/20 fractions say how large it is.
  dataset:
    seed: 0
    robot: ur10
    n_scenes: 100          # over train/val/test: the test split has 20
    train_fraction: 0.7
    val_fraction: 0.1
    test_fraction: 0.2
    tier_cycle: [easy, medium, hard]
    workers: 2             # generation processes
    scanner:
      angular_step_deg: 0.25
  scan2cad:                # with input=scan2cad_pair
    root: ""
    correspondences_file: ""

hydra:
  run:
    dir: runs/benchmark/${now:%Y-%m-%d}/${now:%H-%M-%S}
