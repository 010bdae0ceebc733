"""MRG: the learned multi-instance matcher of the paper (Section 3).

Modules: config (MRGConfig), backbone (KPConv pyramid), data (input builder + ground truth),
ift (instance-focused transformer), ihg (Algorithm 1), fine_matching (Eq. 11, Sinkhorn, SVD),
loss, model (MRGNet), train (training loop), stage (the ``mrg_matching`` pipeline stage).

Importing the package registers ``mrg_matching`` and imports no torch; the network modules
import it themselves.
"""

from . import stage  # noqa: F401  (registers the stage)
