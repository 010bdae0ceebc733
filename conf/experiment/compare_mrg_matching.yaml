# @package _global_
# Paper Table 8: MRG's matching (its dense correspondences, from the trained checkpoint) followed
# by each estimator in place of MRG's own hypotheses, and MRG's hypotheses themselves (row "mrg").
# The rest is the comparison of compare_methods.yaml on the same test split.
#
#   python -m mrg_pipeline +experiment=compare_mrg_matching
#   python -m mrg_pipeline +experiment=compare_mrg_matching mrg_weights.checkpoint=runs/mrg/train/model.pt
defaults:
  - compare_methods
  - /mrg_weights: default   # the network of the correspondences node and of the mrg row
  - _self_

compare:
  methods: [mrg, sequential_ransac, tlinkage, ransacov, ecc, spectral_compat]
  nodes:
    correspondences:
      stage: mrg_matching
      inputs:
        model: preprocess.model_coarse
        scene: preprocess.scene_coarse
        weights: mrg_weights.weights
  notes:
    mrg: "MRG's own hypotheses (no correspondences)"
    sequential_ransac: "on MRG's dense correspondences"
    tlinkage: "on MRG's dense correspondences"
    ransacov: "on MRG's dense correspondences"
    ecc: "on MRG's dense correspondences"
    spectral_compat: "on MRG's dense correspondences"
  not_implemented: {}
  trials: 0
  thetas: []
