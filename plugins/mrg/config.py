"""Configuration of the MRG network (one flat dataclass of primitives, a Hydra structured config)
and of its training (``TrainConfig``, also the config of the ``train_mrg`` pipeline stage).

The same object drives the input builder (``data.py``: voxel sizes, neighbourhoods, ground truth),
the network (``model.py``: widths, switches) and the losses (``loss.py``), and it is saved inside
every checkpoint, so a checkpoint always rebuilds the exact network that wrote it.

Default: sized for a 2-core CPU (about an hour of training to useful accuracy; see
``plugins/mrg/README.md`` for the larger GPU configuration).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from mrg_pipeline.registry import non_key

EMBEDDINGS = ("none", "geo", "gde", "age")
NORM_STATISTICS = ("batch", "fixed")


@dataclass
class MRGConfig:
    # ---- input pyramid (data.py / backbone.py) -------------------------------------------------
    # Level-0 grid (the paper downsamples every cloud to 0.05 m); level l uses voxel_size * 2**l.
    voxel_size: float = 0.05
    num_levels: int = 3
    # Superpoints (P-hat, Q-hat) are the points of this level; dense points are level 0. Level 1
    # (0.1 m) keeps ~70 superpoints on a UR10 model: the coarsest level (0.2 m) leaves ~20, too few
    # for a k = 32 neighbour mask to separate an arm from its surroundings.
    coarse_level: int = 1
    # KPConv radius (in voxels of each level) and neighbour limit (padded with a shadow index).
    radius_factor: float = 2.5
    sigma_factor: float = 2.0
    neighbour_limit: int = 24
    # Superpoint k-NN of the instance-focused transformer, the neighbour mask and IHG. The paper
    # uses 32 (the GPU configuration); 16 halves the transformer's cost on a CPU, and at 0.1 m
    # superpoints a 32-NN ball (~0.35 m) already reaches past an arm's links into its surroundings.
    k: int = 16
    # Point-to-node partition: at most this many dense points per superpoint patch.
    patch_size: int = 16
    # Geodesic distance between superpoints: shortest path on the graph linking superpoints closer
    # than geodesic_edge_factor coarse voxels; paths longer than geodesic_limit (metres), or none
    # (another object across a gap), read as geodesic_limit. 0.5 m is twice the k-NN radius: enough
    # to tell "same surface" (geodesic ~ Euclidean) from "detour or gap", at a third of the
    # Dijkstra time of 1 m.
    geodesic_edge_factor: float = 1.5
    geodesic_limit: float = 0.5
    # ---- ground truth (data.py) ------------------------------------------------------------------
    # Dense points closer than this under a GT pose correspond (1.5 level-0 voxels).
    matching_radius: float = 0.075
    # The neighbour mask marks "same robot instance"; background (-1) and distractor robots (-2)
    # are no instance of the model, so they are never "same instance", not even with each other.
    background_is_instance: bool = False
    # ---- backbone --------------------------------------------------------------------------------
    init_dim: int = 32          # channels at level 0; doubled per level (32-64-128)
    # Statistics of the backbone's group norms: "batch" over all points of the batch (GeoTransformer's
    # practice; a robot's features then change with what else the scan holds, and on a scan of
    # robots alone the neighbour mask collapses), or "fixed": measured over training samples and
    # stored in the checkpoint (train.calibration_samples; docs/training/mrg_default/README.md,
    # "Why fixed norm statistics").
    norm_statistics: str = "batch"
    # ---- instance-focused transformer ------------------------------------------------------------
    use_ift: bool = True        # False: backbone features straight to matching (paper Table 4)
    use_ram: bool = True        # False: plain k-NN self-attention instead of the RAM (Table 3)
    use_nmm: bool = True        # False: no neighbour mask (no m_ij, no mask loss, IHG = top-k)
    embedding_ram: str = "geo"  # geometric term g_ij of the RAM (Table 5: GEO & AGE is best)
    embedding_nmm: str = "age"  # aggregated embedding of the neighbour mask module
    hidden_dim: int = 128       # d
    num_heads: int = 4
    num_blocks: int = 2         # RAM -> cross-attention -> NMM, repeated; block b+1 uses b's mask
    embedding_dim: int = 32     # width of the pair embeddings g_ij / o_ij before W^R
    sigma_d: float = 0.2        # metres: distance scale of the sinusoidal embeddings
    sigma_a: float = 15.0       # degrees: angle scale
    sigma_c: float = 0.02       # surface variation scale of the curvature embedding
    angle_k: int = 3            # reference neighbours of GeoTransformer's angular embedding
    tau: float = 0.5            # confidence threshold of the neighbour mask (paper: 0.5)
    # ---- hypothesis generation -------------------------------------------------------------------
    use_ihg: bool = True        # False: plain top-N_l superpoint correspondences (Table 7)
    num_correspondences: int = 128  # N_l
    # Region growing admits a superpoint when at least this fraction of its k mask entries say
    # "same instance"; 1.0 is Algorithm 1 as written (sum(M[d]) == K), which even the ground-truth
    # mask meets for few of an instance's superpoints, so growth stalls and IHG falls back to
    # top-k; 0.75 grows over most of every instance without reaching the background.
    grow_fraction: float = 0.75
    # ---- fine matching ---------------------------------------------------------------------------
    # Eq. 11: a candidate instance gathers the patches of the first expand_k neighbours of each
    # superpoint of a coarse correspondence (mask-filtered on Q); 1 = the plain patch pair.
    expand_k: int = 16
    max_candidate_points: int = 64
    sinkhorn_iterations: int = 100
    # Dense correspondences: mutual best entries of the assignment with probability above this.
    correspondence_threshold: float = 0.05
    # Weighted SVD per candidate, then refits on the correspondences (of all candidates) within
    # inlier_threshold metres of the pose: GeoTransformer's local-to-global refinement.
    inlier_threshold: float = 0.1
    refine_iterations: int = 2
    min_correspondences: int = 3
    # ---- losses ----------------------------------------------------------------------------------
    positive_overlap: float = 0.1   # patches overlapping >= 10 % are positives (paper)
    circle_pos_margin: float = 0.1  # Delta_p
    circle_neg_margin: float = 1.4  # Delta_n
    circle_log_scale: float = 24.0  # gamma
    num_fine_samples: int = 16      # N_g GT superpoint correspondences per step for the NLL
    # Fine matching in training uses the GT neighbour mask to expand candidates (teacher forcing),
    # so the optimal transport learns on clean instance sets before the mask is learnt.
    train_with_gt_mask: bool = True
    weight_circle: float = 1.0
    weight_nll: float = 1.0
    weight_mask: float = 1.0


# Fields that change the network's parameters or what they mean: a checkpoint fixes them.
ARCHITECTURE_FIELDS = (
    "voxel_size", "num_levels", "coarse_level", "radius_factor", "sigma_factor", "init_dim",
    "use_ift", "use_ram", "use_nmm", "embedding_ram", "embedding_nmm", "hidden_dim", "num_heads",
    "num_blocks", "embedding_dim", "angle_k", "norm_statistics",
)


def check_config(cfg: MRGConfig, owner: str = "mrg") -> None:
    """Raise ValueError naming the first invalid field."""
    positive = ("voxel_size", "radius_factor", "sigma_factor", "geodesic_edge_factor", "geodesic_limit",
                "matching_radius", "sigma_d", "sigma_a", "sigma_c", "inlier_threshold")
    for name in positive:
        if getattr(cfg, name) <= 0:
            raise ValueError(f"{owner}.{name} must be > 0, got {getattr(cfg, name)}")
    at_least_one = ("num_levels", "neighbour_limit", "k", "patch_size", "init_dim", "hidden_dim", "num_heads",
                    "num_blocks", "embedding_dim", "angle_k", "num_correspondences", "expand_k",
                    "max_candidate_points", "sinkhorn_iterations", "num_fine_samples")
    for name in at_least_one:
        if getattr(cfg, name) < 1:
            raise ValueError(f"{owner}.{name} must be >= 1, got {getattr(cfg, name)}")
    if not 0 <= cfg.coarse_level < cfg.num_levels:
        raise ValueError(f"{owner}.coarse_level must be in [0, num_levels={cfg.num_levels}), got {cfg.coarse_level}")
    if cfg.num_levels < 2:
        raise ValueError(f"{owner}.num_levels must be >= 2 (an encoder needs one downsampling), got {cfg.num_levels}")
    for name in ("embedding_ram", "embedding_nmm"):
        if getattr(cfg, name) not in EMBEDDINGS:
            raise ValueError(f"{owner}.{name} must be one of {EMBEDDINGS}, got {getattr(cfg, name)!r}")
    if cfg.norm_statistics not in NORM_STATISTICS:
        raise ValueError(f"{owner}.norm_statistics must be one of {NORM_STATISTICS}, got {cfg.norm_statistics!r}")
    if cfg.hidden_dim % cfg.num_heads:
        raise ValueError(f"{owner}.hidden_dim ({cfg.hidden_dim}) must be divisible by num_heads ({cfg.num_heads})")
    if not 0 < cfg.tau < 1:
        raise ValueError(f"{owner}.tau must be in (0, 1), got {cfg.tau}")
    if not 0 < cfg.grow_fraction <= 1:
        raise ValueError(f"{owner}.grow_fraction must be in (0, 1], got {cfg.grow_fraction}")
    if cfg.min_correspondences < 3:
        raise ValueError(f"{owner}.min_correspondences must be >= 3 (a rigid fit needs 3), got {cfg.min_correspondences}")
    if cfg.refine_iterations < 0:
        raise ValueError(f"{owner}.refine_iterations must be >= 0, got {cfg.refine_iterations}")


def config_to_dict(cfg: MRGConfig) -> dict:
    return dataclasses.asdict(cfg)


def config_from_dict(values: dict) -> MRGConfig:
    """Rebuild a config saved by :func:`config_to_dict`; unknown keys (older checkpoints) raise."""
    known = {f.name for f in dataclasses.fields(MRGConfig)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise ValueError(f"checkpoint config has unknown MRG fields {unknown}; it was written by another version")
    return MRGConfig(**values)


# Training (train.py). Fields marked non_key cannot change the trained weights (where files go,
# threads, the progress bar; resuming gives the same weights as an uninterrupted run), so the
# train_mrg stage leaves them out of its cache key.
@dataclass
class TrainConfig:
    model: MRGConfig = field(default_factory=MRGConfig)
    out_dir: str = non_key("runs/mrg/train")
    data_dir: str = non_key("runs/mrg/samples")
    # ---- data ---------------------------------------------------------------------------------
    source: str = "demo"                  # demo | dataset
    dataset_root: str = ""                # for source=dataset: a root made by plugins.dataset
    dataset_voxel: float = 0.02           # the dataset loader's grid before preprocess (0 = raw scans)
    scenes: int = 8                       # demo: seeds scene_seed .. scene_seed + scenes - 1; dataset: first N
    scene_seed: int = 0
    robot: str = "ur10"
    # demo: several target robots, scene i of a split taking robots[i % len(robots)] (its other
    # builtin robots stay distractors); empty = [robot]. A network that learnt on one arm only
    # must meet every other arm as a stranger.
    robots: list[str] = field(default_factory=list)
    min_instances: int = 2                # demo cells draw their instance count in this range
    max_instances: int = 5
    demo_angular_step_deg: float = 0.3    # demo scanner resolution (0.15 = the demo's default)
    demo_stations: int = 3
    # demo: this fraction of the scenes (drawn per scene from seed and scene seed) is sampled from
    # the cell's meshes all around (scanner.mode "surface", hidden faces too) at a density drawn
    # from surface_density_per_m2 [low, high], instead of scanned. A network that only saw scans
    # mistakes such clouds for something else: its neighbour mask can collapse on them.
    surface_fraction: float = 0.0
    surface_density_per_m2: list[float] = field(default_factory=lambda: [3000.0, 20000.0])
    augmentations: int = 4                # samples per scene
    crop_radius: float = 3.0              # metres around a random instance; 0 keeps the whole scan
    # > 0: a sample's crop radius is at least this times the model's horizontal radius (its farthest
    # point from the base axis), so a 3 m industrial arm is cropped as whole as a cobot is in 3 m.
    crop_model_factor: float = 0.0
    noise_sigma: float = 0.0              # metres of Gaussian jitter
    preprocess_voxel: float = 0.04        # the pipeline's preprocess.voxel_size
    # Validation after every epoch on other scenes (demo seeds val_seed.., or the dataset's val
    # split), one crop each: GT instance recall of the hypotheses and the coarse inlier ratio.
    val_scenes: int = 0
    val_seed: int = 10_000
    val_rotation_deg: float = 15.0        # a GT instance is recalled by a hypothesis within these
    val_translation_m: float = 0.2        # (the paper's Welding-Station thresholds)
    # ---- optimisation -------------------------------------------------------------------------
    epochs: int = 20
    max_steps: int = 0                    # > 0 stops after this many steps in total
    lr: float = 1e-4
    weight_decay: float = 1e-6
    adam_beta1: float = 0.98
    lr_decay: float = 0.95
    grad_clip: float = 10.0               # max gradient norm (0 = off): one odd crop must not derail Adam
    seed: int = 0
    checkpoint_every: int = non_key(50)
    # True: the weights at every epoch's end are also kept as <out_dir>/model_epoch_<E>.pt, so a
    # snapshot can be chosen afterwards on the val benchmark (the training loop's own check on a
    # few crops is too noisy to choose by).
    keep_epoch_weights: bool = non_key(False)
    resume: bool = non_key(True)
    # Warm start: the weights of this checkpoint (a model.pt or a training checkpoint.pt; its
    # architecture fields must equal model.*) instead of a random initialisation; the optimiser,
    # schedule and step start afresh. Ignored when out_dir holds a checkpoint to resume.
    init_weights: str = ""
    # True: init_weights may have other architecture fields (a coarser voxel, another embedding):
    # every tensor whose name and shape fit this run's network is loaded, the others keep their
    # random initialisation (listed in <out_dir>/warm_start.json). Fine-tuning a trained network
    # into another configuration costs a fraction of training it from random weights.
    init_partial: bool = False
    device: str = non_key("cpu")
    # On a shared CPU one thread per process is several times faster than two: OpenMP threads of
    # small ops spin against the other processes.
    threads: int = non_key(1)
    workers: int = non_key(2)                      # KD-tree threads while building samples
    # Processes that build the samples, a scene each at a time (scenes are independent, and a
    # sample is a function of its scene and index, so the files are the same for any count).
    sample_processes: int = non_key(1)
    # norm_statistics "fixed": the norms' statistics are measured over this many training samples
    # (the first of the sample list) before the first step and again at the start of every epoch.
    calibration_samples: int = 32
    progress: bool = non_key(True)
