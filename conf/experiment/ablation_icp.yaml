# @package _global_
# Paper Table 9: the filter's final ICP, point-to-point against point-to-plane (and none).
#
#   python -m mrg_pipeline +experiment=ablation_icp
#   python -m mrg_pipeline +experiment=ablation_icp 'compare.rows.MRG + point-to-plane.method=sequential_ransac'
defaults:
  - _mrg_ablation
  - _self_

compare:
  rows:
    "point-to-point": {method: mrg, filter: {icp: point_to_point}}
    "point-to-plane": {method: mrg, filter: {icp: point_to_plane}}
    "no ICP": {method: mrg, filter: {icp: none}}
