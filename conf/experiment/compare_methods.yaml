# @package _global_
# The method comparison (paper Tables 1/2, Fig. 11, Fig. 12, Table 10): the benchmark of
# +experiment=benchmark once per estimator, on the same cached correspondences; writes compare.md,
# compare.json and PNG plots into the run dir (plugins/benchmark/compare.py).
#
#   python -m mrg_pipeline +experiment=compare_methods                       # 20 test scenes
#   python -m mrg_pipeline +experiment=compare_methods benchmark.max_scenes=6 compare.trials=0
#   python -m mrg_pipeline +experiment=compare_methods benchmark.split=val 'compare.methods=[ecc,ppf]'
#   python -m mrg_pipeline +experiment=compare_methods compare.trials=15 compare.trial_scenes=100 \
#       benchmark.dataset.n_scenes=500                                                 # the paper's Fig. 12
#
# `python -m mrg_pipeline +experiment=compare_methods ...` runs the same (the CLI dispatches `compare:`).
defaults:
  - benchmark
  - learning_free          # the FPFH correspondences every correspondence-based estimator shares
  - _self_

compare:
  methods: [sequential_ransac, tlinkage, ransacov, ecc, spectral_compat, pointclm, consac, ppf]
  # filtered: estimator + filter_optimize (the pipeline); alone: the estimator's own output, as the
  # paper scores its baselines (direct_registrations stands in for the filter).
  variants: [filtered, alone]
  overrides: {}            # per method, both variants, e.g. {ecc: {min_degree: 10}}
  # The alone rows score each method's own output, so its own outlier rejection must be strict;
  # the defaults (conf/estimator/*.yaml) keep weak instances for filter_optimize to verify. Each
  # value is the best of a sweep on the val split, scored alone (MF o2o):
  alone_overrides:
    sequential_ransac: {min_inliers: 25}
    tlinkage: {min_cluster_size: 20}
    ransacov: {min_gain: 30}
    ecc: {max_seeds: 300, min_cluster_size: 20}
    spectral_compat: {min_inliers: 25}            # was `pointclm`
    ppf: {min_votes: 150}
    # the learned ones, on the first 5 val scenes (docs/compare_methods_learned.md):
    consac: {min_gain: 30, min_inliers: 25}
    pointclm: {min_inliers: 25}
  nodes: {}                # replaced for every method, e.g. Table 8: {correspondences: <MRG matching node>}
  not_implemented: {}
  notes:
    spectral_compat: "learning-free PointCLM: spatial compatibility instead of the contrastive embedding"
    pointclm: "learned contrastive embedding (checkpoints/pointclm_ur10.pt)"
    consac: "learned conditional sampler (checkpoints/consac_ur10.pt)"
    ecc: "deterministic (no seed)"
    ppf: "votes on the clouds (no correspondences); deterministic"
    tlinkage: "local minimal samples"
    ransacov: "greedy max coverage"
  # Fig. 12: MR mean/std over seeds 0..trials-1 on the first trial_scenes scenes (paper: 15 x 100).
  trials: 3
  trial_scenes: 3
  trial_variant: filtered
  # Table 10: filter.theta sweep on the first theta_scenes scenes.
  thetas: [0.6, 0.7, 0.8, 0.9]
  theta_scenes: 3
  plots: true

hydra:
  run:
    dir: runs/compare/${now:%Y-%m-%d}/${now:%H-%M-%S}
