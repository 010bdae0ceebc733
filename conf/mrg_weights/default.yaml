# The MRG network's weights from a checkpoint file, keyed by the file's content (two paths to one
# file share the cache entry). checkpoint: a file written by `python -m plugins.mrg.train` (its
# model.pt). By default the network `+experiment=adapt` stored for this model file's content
# (runs/adapted/<sha256>/model.pt, from the directory the run starts in), else the shipped one,
# plugins/mrg/checkpoints/mrg_default.pt (plugins/mrg/weights.py adapted_checkpoint):
#
#   python -m mrg_pipeline mrg_weights.checkpoint=runs/mrg/train/model.pt
#
# Experiments that train the network swap this node for conf/mrg_weights/train.yaml (same output).
defaults:
  - /schema/mrg_weights@_here_
  - _self_
stage: mrg_weights
checkpoint: ${mrg_checkpoint:${oc.select:input.model,null}}
