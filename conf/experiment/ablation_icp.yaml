# @package _global_
# Paper Table 9: point-to-point against point-to-plane as the distance of the overlap and outlier
# (inlier) filtering, filter.overlap_distance (the paper's meaning); the ICP variants of the
# filter's final refinement are extra rows.
#
#   python -m mrg_pipeline +experiment=ablation_icp
#   python -m mrg_pipeline +experiment=ablation_icp 'compare.rows.MRG + point-to-plane.method=sequential_ransac'
defaults:
  - _mrg_ablation
  - _self_

compare:
  rows:
    "point-to-point": {method: mrg, filter: {overlap_distance: point}}
    "point-to-plane": {method: mrg, filter: {overlap_distance: plane}}
    "ICP point-to-point (extra)": {method: mrg, filter: {icp: point_to_point}}
    "ICP point-to-plane (extra)": {method: mrg, filter: {icp: point_to_plane}}
    "no ICP (extra)": {method: mrg, filter: {icp: none}}
