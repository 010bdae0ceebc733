# Source node: one scene of a generated dataset (plugins/dataset/FORMAT.md), e.g.
#   python -m mrg_pipeline input=dataset_scene input.root=runs/cache/dataset/<key> input.scene_id=test_00000
# The benchmark (+experiment=benchmark) sets root, split and scene_id for every scene itself.
defaults:
  - /schema/load_dataset_scene@_here_
  - _self_
stage: load_dataset_scene
root: ""
split: test
scene_id: ""
# The cache key hashes this file's content, so keep it derived from the three fields above.
scene_file: ${.root}/${.split}/${.scene_id}.mcap
model: ${.scene_file}      # what exports record as the model's file (the scene file holds it)
