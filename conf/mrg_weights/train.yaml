# The MRG network trained inside the pipeline (plugins/mrg/train_mrg.py): the paper's
# architecture from random weights, the first run of the shipped checkpoint's lineage with this
# version's loss (docs/training/mrg_default/README.md, which also has the fine-tunings
# that made the shipped network), cached by these settings
# and the code that makes the samples; a config change trains a new network, anything
# downstream (tau, theta, k, the filter) reuses it. The run's checkpoints and loss curves go to
# <out_dir>/<run digest>/, so a killed run started again resumes its training.
#
#   python -m mrg_pipeline +experiment=mrg_train mrg_weights.epochs=40 mrg_weights.model.k=32
defaults:
  - /schema/train_mrg@_here_
  - _self_
stage: train_mrg
out_dir: runs/mrg/stage_train   # relative to the directory you run from
data_dir: runs/mrg/samples      # training samples, shared by runs with the same data settings
scenes: 24
augmentations: 4
val_scenes: 3
epochs: 25
checkpoint_every: 100
progress: false
