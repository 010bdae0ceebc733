"""CPU seconds per training step of the ablation networks that have not been trained (Tables 3-6).

Takes training samples written by ``python -m plugins.mrg.train`` (its ``<data_dir>/<key>/``
folder), rebuilds each one for every network configuration (the sample's level-0 points, labels
and ground truth through ``data.build_inputs``: k and the embeddings' inputs change with the row),
and times forward + loss + backward + Adam step with ``time.process_time`` (this process's CPU
time, which a loaded machine inflates far less than the wall clock). One warm-up step per row.

    python -m plugins.mrg.train out_dir=/tmp/steps data_dir=/tmp/steps/samples scenes=1 augmentations=4 \\
        epochs=1 max_steps=1 progress=false                    # four samples of the default data settings
    OMP_NUM_THREADS=1 python scripts/training_step_cost.py /tmp/steps/samples/<key>

Prints one line per row: CPU s per step and the hours a training of conf/mrg_weights/train.yaml
(25 epochs of 96 samples = 2400 steps) takes at that rate on one core.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

STEPS = 2400  # conf/mrg_weights/train.yaml: 24 scenes x 4 augmentations x 25 epochs

ROWS = {
    "Table 3 ID4/ID5 = Table 5 GEO & AGE = Table 6 k=16 (the paper's architecture, CPU widths)": {},
    "Table 3 ID1 backbone": {"use_ram": False, "use_nmm": False},
    "Table 3 ID2 + RAM": {"use_nmm": False},
    "Table 3 ID3 + NMM": {"use_ram": False},
    "Table 4 without IFT": {"use_ift": False},
    "Table 5 None & None": {"embedding_ram": "none", "embedding_nmm": "none"},
    "Table 5 GEO & None": {"embedding_nmm": "none"},
    "Table 5 GEO & GEO": {"embedding_nmm": "geo"},
    "Table 5 GEO & GDE": {"embedding_nmm": "gde"},
    "Table 5 GDE & GDE": {"embedding_ram": "gde", "embedding_nmm": "gde"},
    "Table 5 GDE & AGE": {"embedding_ram": "gde"},
    "Table 5 AGE & AGE": {"embedding_ram": "age"},
    "Table 5 None & AGE": {"embedding_ram": "none"},
    "Table 6 k=4": {"k": 4},
    "Table 6 k=8": {"k": 8},
    "Table 6 k=32": {"k": 32},
    "Table 6 k=48": {"k": 48},
    "Table 6 k=64": {"k": 64},
}


def main(argv: list[str]) -> int:
    import torch

    from plugins.mrg.config import MRGConfig
    from plugins.mrg.data import build_inputs, load_sample
    from plugins.mrg.loss import MRGLoss
    from plugins.mrg.model import MRGNet

    torch.set_num_threads(1)
    folder = Path(argv[0])
    samples = [load_sample(p) for p in sorted(folder.glob("sample_*.pt"))]
    if len(samples) < 2:
        sys.exit(f"{folder}: need at least 2 sample_*.pt (one warm-up step, then timed ones)")
    only = argv[1:]
    for label, fields in ROWS.items():
        if only and not any(o in label for o in only):
            continue
        cfg = dataclasses.replace(MRGConfig(), **fields)
        torch.manual_seed(0)
        net = MRGNet(cfg)
        net.train()
        criterion = MRGLoss(cfg)
        optimizer = torch.optim.Adam(net.parameters(), lr=1e-4)
        seconds = []
        for index, sample in enumerate(samples):
            model, scene, gt = sample["model"], sample["scene"], sample["gt"]
            model_points, scene_points = (side["fine_points"].numpy().astype(np.float64) for side in (model, scene))
            batch = build_inputs(model_points, scene_points, cfg, scene_labels=scene["fine_labels"].numpy(),
                                 gt_transforms=gt["transforms"].numpy())
            tick = time.process_time()
            loss = criterion(net(batch), batch)
            optimizer.zero_grad(set_to_none=True)
            loss["total"].backward()
            optimizer.step()
            if index:  # the first step is the warm-up
                seconds.append(time.process_time() - tick)
        per_step = float(np.mean(seconds))
        print(f"| {label} | {per_step:.2f} | {per_step * STEPS / 3600:.1f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
