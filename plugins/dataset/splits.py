"""The generality protocol's named splits (plugins/dataset/SPLITS.md): DatasetConfig presets kept
as YAML files in ``conf/dataset/``, read here without Hydra and, in the pipeline, as a config group
(``+dataset@benchmark.dataset=<name>``).

    from plugins.dataset.splits import preset_config
    cfg = preset_config("unseen_family", n_scenes=6)         # a DatasetConfig
    python -m plugins.dataset --preset unseen_family           # generate it, print its root

:func:`check_protocol` is what keeps the protocol honest: no arm of a held-out family and no
scanner setting of the held-out scanner may appear in the training and tuning preset.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

PRESET_DIR = Path(__file__).resolve().parents[2] / "conf" / "dataset"

# The families no training or tuning split may contain (plugins.synth.catalogue families).
HELD_OUT_FAMILIES = ("kinova", "abb_irb", "unimation")
# Presets that train and tune (their val split chooses defaults and thresholds); every other
# preset is a test split, run once per version.
TRAINING_PRESETS = ("generality_train",)
UNSEEN_SCANNER_PRESET = "unseen_scanner"
_RANGED = ("angular_step_deg", "range_noise_sigma_m", "registration_sigma_m", "registration_sigma_deg",
           "mixed_pixel_probability")


def preset_names() -> list[str]:
    """Every preset (``conf/dataset/<name>.yaml``; names starting with ``_`` are shared parts)."""
    return sorted(p.stem for p in PRESET_DIR.glob("*.yaml") if not p.stem.startswith("_"))


def _load(name: str) -> DictConfig:
    path = PRESET_DIR / f"{name}.yaml"
    if not path.is_file():
        raise ValueError(f"dataset preset '{name}' does not exist ({path}); presets: {', '.join(preset_names())}")
    node = OmegaConf.load(path)
    parts = list(node.pop("defaults", []) or [])
    merged = OmegaConf.create({})
    own_done = False
    for part in parts or ["_self_"]:
        if part == "_self_":
            merged = OmegaConf.merge(merged, node)
            own_done = True
        else:
            merged = OmegaConf.merge(merged, _load(str(part)))
    return merged if own_done else OmegaConf.merge(merged, node)


def preset(name: str) -> dict[str, Any]:
    """The preset's DatasetConfig fields as a plain dict (its ``defaults`` resolved, as Hydra does)."""
    return OmegaConf.to_container(_load(name), resolve=True)


def preset_config(name: str, **overrides):
    """A validated DatasetConfig of preset ``name``; keyword arguments override its fields."""
    from .synthetic.generate import as_dataset_config

    return as_dataset_config(OmegaConf.merge(_load(name), OmegaConf.create(overrides)))


def check_protocol() -> list[str]:
    """Protocol violations (empty when the presets keep the held-out families and scanner out of
    training and tuning): one line each, naming the preset and what leaks."""
    from plugins.synth.catalogue import CATALOGUE

    from .synthetic.generate import as_dataset_config

    problems = []
    unseen = as_dataset_config(_load(UNSEEN_SCANNER_PRESET)).scanner_variation
    for name in TRAINING_PRESETS:
        cfg = as_dataset_config(_load(name))
        for robot in [cfg.robot, *cfg.robots, *cfg.distractors]:
            family = CATALOGUE[robot].family if robot in CATALOGUE else None
            if family in HELD_OUT_FAMILIES:
                problems.append(f"{name}: '{robot}' is of the held-out family '{family}'")
        if "val" not in cfg.splits or cfg.val_fraction <= 0:
            problems.append(f"{name}: has no val split to tune on")
        for field in _RANGED:
            low, high = getattr(unseen, field), getattr(cfg.scanner_variation, field)
            if not low or not high:
                problems.append(f"{name}: scanner_variation.{field} must be a range in both it and "
                                f"{UNSEEN_SCANNER_PRESET} to be held out")
            elif low[0] <= high[-1] and high[0] <= low[-1]:
                problems.append(f"{name}: scanner_variation.{field} {list(high)} overlaps {UNSEEN_SCANNER_PRESET}'s "
                                f"{list(low)}")
        if set(unseen.export_voxel_m) & set(cfg.scanner_variation.export_voxel_m):
            problems.append(f"{name}: export_voxel_m shares values with {UNSEEN_SCANNER_PRESET}'s")
    held_out = as_dataset_config(_load("unseen_family"))
    if any((CATALOGUE[r].family if r in CATALOGUE else None) not in HELD_OUT_FAMILIES for r in held_out.robots):
        problems.append("unseen_family: every target robot must be of a held-out family")
    return problems
