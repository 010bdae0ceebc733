"""MRG: the learned multi-instance matcher of the paper (Section 3).

Modules: config (MRGConfig), backbone (KPConv pyramid), data (input builder + ground truth),
ift (instance-focused transformer), ihg (Algorithm 1), fine_matching (Eq. 11, Sinkhorn, SVD),
loss, model (MRGNet), train (training loop), matching (the ``mrg_matching`` stage), weights (the
``mrg_weights`` stage: a checkpoint file as the network's weights, adapted or shipped by default),
checkpoint_io (reading checkpoints into NetworkWeights and MRGNet), runtime (threads and
precision), orientations (the model's mountings tried), train_mrg (the ``train_mrg`` stage:
training as a cached pipeline node, the same weights output).

The stages register through plugins/__init__.py's STAGE_MODULES; importing them imports no torch
(the network modules import it themselves).
"""
