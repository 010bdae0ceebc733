"""Every difference between a checkpoint's network and the paper's architecture, as a markdown table.

The shipped network's values are read from the checkpoint (its stored MRGConfig, and the widths
from its weight tensors) and from the defaults ``mrg_matching`` runs it with (the inference-time
fields it replaces); nothing is typed in. The reference is the paper where it states a value
(Section 4.1, Algorithm 1, the tables' best rows, the loss section) and GeoTransformer's 3DMatch
configuration (the paper's coarse-to-fine base, its reference [13]) where the paper gives none.

    .venv/bin/python scripts/checkpoint_differences.py                      # the shipped checkpoint
    .venv/bin/python scripts/checkpoint_differences.py path/to/model.pt

docs/training/mrg_default/README.md holds this script's output for the shipped
checkpoint; tests/plugins/mrg/test_checkpoint_readme.py checks that it still does.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

PAPER = "paper"
GEOTRANSFORMER = "GeoTransformer 3DMatch"

# field -> (reference value, where it comes from). Fields the paper and GeoTransformer leave open
# are listed in NOT_STATED instead; every MRGConfig field is in one of the two (or is embedding_dim).
REFERENCE = {
    "voxel_size": (0.05, f"{PAPER} §4.1: every cloud downsampled to 0.05 m"),
    "k": (32, f"{PAPER} §4.1: k = 32 on both datasets"),
    "tau": (0.5, f"{PAPER} §4.1: mask confidence 0.5"),
    "grow_fraction": (1.0, f"{PAPER} Algorithm 1: a superpoint joins when sum(M[d]) == K"),
    "use_ift": (True, f"{PAPER} Table 3 ID5 / Table 4"),
    "use_ram": (True, f"{PAPER} Table 3 ID5"),
    "use_nmm": (True, f"{PAPER} Table 3 ID5"),
    "use_ihg": (True, f"{PAPER} Table 3 ID5"),
    "embedding_ram": ("geo", f"{PAPER} Table 5: GEO & AGE is MRG"),
    "embedding_nmm": ("age", f"{PAPER} Table 5: GEO & AGE is MRG"),
    "positive_overlap": (0.1, f"{PAPER} §3.5: positives share >= 10 % overlap"),
    "circle_pos_margin": (0.1, f"{PAPER} §3.5: Delta_p = 0.1"),
    "circle_neg_margin": (1.4, f"{PAPER} §3.5: Delta_n = 1.4"),
    "norm_statistics": ("batch", f"{GEOTRANSFORMER}: group norm over the batch's points"),
    "num_levels": (4, f"{GEOTRANSFORMER}: 4 KPConv stages"),
    "coarse_level": (3, f"{GEOTRANSFORMER}: superpoints at the coarsest stage"),
    "init_dim": (64, f"{GEOTRANSFORMER}: backbone init_dim 64"),
    "hidden_dim": (256, f"{GEOTRANSFORMER}: transformer hidden_dim 256 (the paper's d is not given)"),
    "num_heads": (4, f"{GEOTRANSFORMER}: 4 heads"),
    "num_blocks": (3, f"{GEOTRANSFORMER}: blocks [self, cross] x 3"),
    "patch_size": (64, f"{GEOTRANSFORMER}: num_points_in_patch 64"),
    "num_correspondences": (256, f"{GEOTRANSFORMER}: 256 superpoint correspondences (the paper's N_l is not given)"),
    "matching_radius": (0.05, f"{GEOTRANSFORMER}: ground-truth matching radius 0.05 m (2 voxels of 0.025)"),
    "radius_factor": (2.5, f"{GEOTRANSFORMER}: base_radius 2.5"),
    "sigma_factor": (2.0, f"{GEOTRANSFORMER}: base_sigma 2.0"),
    "sigma_d": (0.2, f"{GEOTRANSFORMER}: sigma_d 0.2"),
    "sigma_a": (15.0, f"{GEOTRANSFORMER}: sigma_a 15"),
    "angle_k": (3, f"{GEOTRANSFORMER}: angle_k 3"),
    "sinkhorn_iterations": (100, f"{GEOTRANSFORMER}: 100 Sinkhorn iterations"),
}
# The paper's g_ij is in R^{1 x d} and W^R in R^{d x d}: the pair embedding is as wide as the features.
EMBEDDING_IS_HIDDEN = f"{PAPER} §3.2: g_ij in R^(1 x d), W^R in R^(d x d): as wide as the features (d)"
NOT_STATED = ("neighbour_limit", "geodesic_edge_factor", "geodesic_limit", "background_is_instance", "sigma_c",
              "expand_k", "max_candidate_points", "correspondence_threshold", "inlier_threshold", "refine_iterations",
              "min_correspondences", "circle_log_scale", "num_fine_samples", "train_with_gt_mask", "weight_circle",
              "weight_nll", "weight_mask")


def _fmt(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def _blocks(tensors: dict, prefix: str) -> int:
    """How many numbered blocks ``<prefix>.<i>.`` the weights hold."""
    return len({n[len(prefix) + 1:].split(".")[0] for n in tensors if n.startswith(prefix + ".")})


def tensor_widths(tensors: dict, levels: int) -> list[tuple[str, str, str]]:
    """(what, the checkpoint's value read from its weight shapes, GeoTransformer 3DMatch's)."""
    backbone = []
    for level in range(levels):
        prefix = f"backbone.encoders.{level}."
        expand = sorted(n for n in tensors if n.startswith(prefix) and n.endswith("expand.linear.weight"))
        if expand:
            backbone.append(str(int(tensors[expand[-1]].shape[0])))
    out = [("backbone channels per level", "-".join(backbone), "64-128-256-512 (init_dim 64, doubled per stage)")]
    if "transformer.input.weight" in tensors:
        out.append(("transformer width d", str(int(tensors["transformer.input.weight"].shape[0])), "256"))
    relation = sorted(n for n in tensors if n.endswith("attention.relation.weight"))
    if relation:
        out.append(("pair embedding width (input of W^R)", str(int(tensors[relation[0]].shape[1])),
                    "d (paper: W^R in R^(d x d))"))
    ffn = sorted(n for n in tensors if n.startswith("transformer.") and n.endswith("ffn.mlp.0.weight"))
    if ffn:
        out.append(("feed-forward hidden width", str(int(tensors[ffn[0]].shape[0])), "2 d = 512"))
    mask = sorted(n for n in tensors if n.endswith("point_proj.weight"))
    if mask:
        out.append(("mask head width", str(int(tensors[mask[0]].shape[0])), "not stated"))
    out.append(("RAM / cross-attention / NMM blocks", f"{_blocks(tensors, 'transformer.ram')} / "
                f"{_blocks(tensors, 'transformer.cross')} / {_blocks(tensors, 'transformer.nmm')}",
                "3 self + 3 cross (GeoTransformer)"))
    return out


def differences(checkpoint: str) -> str:
    """The markdown table (and the lines under it) for ``checkpoint``."""
    from plugins.mrg.config import MRGConfig
    from plugins.mrg.model import checkpoint_config, read_checkpoint
    from plugins.mrg.matching import MRGMatchingConfig, inference_config

    state = read_checkpoint(checkpoint, "checkpoint")
    trained = checkpoint_config(state, checkpoint, "checkpoint")
    stage = MRGMatchingConfig()
    run = inference_config(trained, stage)
    tensors = state["model"]
    parameters = sum(int(t.numel()) for t in tensors.values() if t.is_floating_point())
    rows, same = [], []
    for field in dataclasses.fields(MRGConfig):
        name = field.name
        if name == "embedding_dim":
            if trained.embedding_dim == trained.hidden_dim:
                same.append(name)
            else:
                rows.append(f"| `{name}` | {trained.embedding_dim} | {run.embedding_dim} | d (`hidden_dim`, here "
                            f"{trained.hidden_dim}) | {EMBEDDING_IS_HIDDEN} |")
            continue
        if name in REFERENCE:
            reference, source = REFERENCE[name]
        else:
            continue
        trained_value, run_value = getattr(trained, name), getattr(run, name)
        if trained_value == reference and run_value == reference:
            same.append(name)
            continue
        rows.append(f"| `{name}` | {_fmt(trained_value)} | {_fmt(run_value)} | {_fmt(reference)} | {source} |")
    widths = tensor_widths(tensors, trained.num_levels)
    lines = [
        f"Read from `{Path(checkpoint).name}` (step {int(state.get('step', 0))}, {parameters:,} parameters) by "
        "`scripts/checkpoint_differences.py`. \"trained\": the checkpoint's stored config; \"as run\": with the "
        "inference-time fields `mrg_matching` replaces (its defaults); reference: the paper, or GeoTransformer's "
        "3DMatch configuration where the paper gives no value.",
        "",
        "| field | trained | as run | reference | source of the reference |",
        "|---|---|---|---|---|",
        *rows,
        "",
        "Widths read from the weight tensors' shapes:",
        "",
        "| what | checkpoint | reference |",
        "|---|---|---|",
        *(f"| {what} | {value} | {reference} |" for what, value, reference in widths),
        "",
        "Equal to the reference: " + ", ".join(f"`{n}`" for n in same) + ".",
        "Neither the paper nor GeoTransformer fixes: " + ", ".join(f"`{n}`" for n in NOT_STATED) + ".",
    ]
    return "\n".join(lines) + "\n"


def main(argv: list[str]) -> int:
    from plugins.mrg.checkpoint_io import DEFAULT_CHECKPOINT

    print(differences(argv[0] if argv else DEFAULT_CHECKPOINT), end="")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
