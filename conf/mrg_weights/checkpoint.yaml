# The MRG network's weights from a checkpoint file (plugins/mrg/checkpoints/mrg_default.pt by
# default; any model.pt written by `python -m plugins.mrg.train`), keyed by the file's content.
defaults:
  - /schema/mrg_weights@_here_
  - _self_
stage: mrg_weights
