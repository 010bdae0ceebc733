"""The MRG network as a chain of named stage modules (GeoTransformer experiments/*/model.py style).

    backbone        KPConvFPN: stacked model and scene -> superpoint features (coarse level), dense features (level 0)
    transformer     InstanceFocusedTransformer: fused V^P, V^Q (L2-normalised), neighbour mask A / M^Q
    hypothesis      IHG (Algorithm 1), inference only; training samples GT superpoint correspondences
    fine_matching   candidate sets (Eq. 11) -> optimal transport -> dense correspondences -> poses

``forward(batch)`` in training mode returns what the losses need; in eval mode it returns the
hypotheses. All poses are model -> scene in the batch's local frames.

Names: the paper's P is the model (the CAD model's cloud), Q the scene (the scan); a name says
which with ``model``/``scene`` and, where both levels occur, ``_coarse`` (superpoints) or
``_fine`` (dense points), as GeoTransformer says ``ref_``/``src_`` and ``_c``/``_f``.
"""

from __future__ import annotations

import dataclasses

import torch
from torch import nn

from .backbone import KPConvFPN
from .config import ARCHITECTURE_FIELDS, EMBEDDINGS, MRGConfig, check_config
from .fine_matching import FineMatching
from .ift import InstanceFocusedTransformer
from .ihg import generate_hypotheses


def sample_gt_correspondences(overlap: torch.Tensor, threshold: float, count: int):
    """GT superpoint correspondences for the fine-matching loss: up to ``count`` (scene, model)
    pairs with overlap > threshold, drawn without replacement with probability ~ overlap (torch
    RNG, so a seeded run draws the same pairs). Returns (C,) scene, (C,) model superpoint indices."""
    scene, model = (overlap > threshold).nonzero(as_tuple=True)
    if len(scene) > count:
        pick = torch.multinomial(overlap[scene, model], count, replacement=False)
        scene, model = scene[pick], model[pick]
    return scene, model


class MRGNet(nn.Module):
    def __init__(self, cfg: MRGConfig) -> None:
        super().__init__()
        check_config(cfg)
        self.cfg = cfg
        self.backbone = KPConvFPN(cfg.num_levels, cfg.coarse_level, cfg.init_dim, cfg.voxel_size,
                                  cfg.radius_factor, cfg.sigma_factor)
        if cfg.norm_statistics == "fixed":
            self.backbone.use_fixed_statistics()
        self.transformer = InstanceFocusedTransformer(cfg, self.backbone.coarse_dim)
        self.fine_matching = FineMatching(cfg)

    def forward(self, batch: dict, cfg: MRGConfig | None = None) -> dict:
        """``cfg`` replaces the network's config for inference-time settings (k is baked into the
        batch, tau, IHG, fine matching); architecture fields must equal the network's."""
        cfg = cfg or self.cfg
        model, scene = batch["model"], batch["scene"]
        lengths = batch["backbone"]["lengths"]

        # stage: backbone
        coarse, fine = self.backbone(batch["backbone"])
        n_model_coarse, n_model_fine = int(lengths[cfg.coarse_level, 0]), int(lengths[0, 0])
        model_feats_fine, scene_feats_fine = fine[:n_model_fine], fine[n_model_fine:]

        # stage: instance-focused transformer
        out = self.transformer(coarse[:n_model_coarse], coarse[n_model_coarse:], model, scene, cfg.tau)

        if self.training:
            # stage: fine matching on sampled GT superpoint correspondences (the NLL's pairs)
            gt = batch["gt"]
            scene_index_coarse, model_index_coarse = sample_gt_correspondences(
                gt["overlap"], cfg.positive_overlap, cfg.num_fine_samples)
            out["fine"], out["fine_instance"] = None, None
            if len(scene_index_coarse):
                # A network without a neighbour mask expands candidates over every neighbour, in
                # training as at inference; with one, teacher forcing uses the GT mask.
                keep = None
                if cfg.use_ift and cfg.use_nmm:
                    keep = scene["gt_mask"] if cfg.train_with_gt_mask else out["mask"]
                out["fine"] = self.fine_matching.match(model_index_coarse, scene_index_coarse, model_feats_fine,
                                                       scene_feats_fine, model, scene, keep, cfg)
                out["fine_instance"] = gt["instance"][scene_index_coarse, model_index_coarse].long()
            return out

        # stage: instance hypothesis generation (Algorithm 1)
        coarse_corr = generate_hypotheses(out["model_feats_coarse"], out["scene_feats_coarse"], scene["coarse_points"],
                                          scene["knn"], out["mask"], cfg.num_correspondences, cfg.use_ihg,
                                          cfg.grow_fraction)
        out["coarse"] = coarse_corr
        # stage: fine matching + pose per candidate
        matched = self.fine_matching.match(coarse_corr["model"], coarse_corr["scene"], model_feats_fine,
                                           scene_feats_fine, model, scene, out["mask"], cfg)
        out.update(self.fine_matching.hypotheses(matched, model, scene, cfg))
        return out


def create_model(cfg: MRGConfig) -> MRGNet:
    return MRGNet(cfg)


# ---------------------------------------------------------------------------------------------
# Checkpoint files: read them, and say which setting to change when they do not fit
# ---------------------------------------------------------------------------------------------

TRAIN_HINT = "a model.pt written by `python -m plugins.mrg.train` (see plugins/mrg/README.md)"


class CheckpointError(ValueError):
    """A checkpoint file cannot be used; the message names the file, the setting and the fix."""


def read_checkpoint(path, field: str, device="cpu", fix: str | None = None) -> dict:
    """The dict saved by ``train.py`` ({"model": state_dict, "config": MRGConfig as dict, ...}).

    ``field`` is the setting that named the file (``mrg_matching.checkpoint``) and ``fix`` what to
    do about a bad one (default: point the field at a trained model.pt), for the messages.
    Raises CheckpointError for a file that is no checkpoint (random bytes, text, truncated) and for
    bare weights without their config, whose shapes are then used to suggest the config.
    """
    fix = fix or f"point {field} at {TRAIN_HINT}"
    try:
        state = torch.load(path, map_location=device, weights_only=False)
    except Exception as error:  # torch raises UnpicklingError, RuntimeError, EOFError, ... by file kind
        raise CheckpointError(
            f"{field} '{path}' is not a readable PyTorch checkpoint ({type(error).__name__}: {error}); it is "
            f"truncated or another kind of file: {fix}") from error
    if _is_weights(state):
        guess, exact = fit_architecture(MRGConfig(), state)
        if not exact:
            raise CheckpointError(f"{field} '{path}' holds network weights that fit no MRG network (another model's "
                                  f"weights?); {fix}")
        raise CheckpointError(
            f"{field} '{path}' holds bare network weights without the MRGConfig they were built with; save them as "
            f"{{'model': weights, 'config': config_to_dict(MRGConfig({_config_hint(guess)}))}} (the values that fit "
            f"their shapes; check them against the training run), or {fix}")
    if not isinstance(state, dict) or not _is_weights(state.get("model")) or not isinstance(state.get("config"), dict):
        found = sorted(map(str, state)) if isinstance(state, dict) else type(state).__name__
        raise CheckpointError(
            f"{field} '{path}' is not an MRG checkpoint: it needs 'model' (the weights) and 'config' (a dict), "
            f"found {found}; {fix}")
    return state


def checkpoint_config(state: dict, path, field: str, fix: str | None = None) -> MRGConfig:
    """The checkpoint's stored MRGConfig, validated; errors name the file."""
    fix = fix or f"point {field} at {TRAIN_HINT}"
    from .config import config_from_dict

    try:
        cfg = config_from_dict(state["config"])
        check_config(cfg, "config")
    except (ValueError, TypeError) as error:
        raise CheckpointError(f"{field} '{path}' has an unusable stored config: {error}; {fix}") from error
    return cfg


def check_weights(cfg: MRGConfig, state: dict, path, field: str, fix: str | None = None) -> None:
    """Raise what :func:`load_weights` would, without building the network in memory (meta device)."""
    with torch.device("meta"):
        expected = MRGNet(cfg).state_dict()
    _check_fit(expected, cfg, state, path, field, fix)


def load_weights(model: MRGNet, state: dict, path, field: str, fix: str | None = None) -> None:
    """``model.load_state_dict(state["model"])``, or a CheckpointError naming the MRGConfig fields
    whose values would make the weights fit (the stored config then does not describe them)."""
    fix = _check_fit(model.state_dict(), model.cfg, state, path, field, fix)
    try:
        model.load_state_dict(state["model"])
    except RuntimeError as error:  # same shapes, so this is a dtype or storage problem of the file
        raise CheckpointError(f"{field} '{path}': its weights cannot be loaded ({error}); {fix}") from error


def _check_fit(expected: dict, cfg: MRGConfig, state: dict, path, field: str, fix: str | None) -> str:
    """Raise a CheckpointError when ``state["model"]`` has other tensors or shapes than ``expected``
    (the state_dict of MRGNet(cfg)); returns the fix text."""
    fix = fix or f"point {field} at {TRAIN_HINT}"
    weights = state["model"]
    if _signature_of(expected) == _signature_of(weights):
        return fix
    changed, exact = fit_architecture(cfg, weights)
    stored = state.get("config", {})
    said = ", ".join(f"{name}={getattr(cfg, name)!r}" + ("" if name in stored else " (absent: the default)")
                     for name in changed)
    if changed and exact:
        raise CheckpointError(
            f"{field} '{path}': its weights were trained with {_config_hint(changed)}, but the config stored "
            f"with them says {said}, so they do not fit the network it describes (the config was edited, or "
            f"saved from another run); save the checkpoint again with the training run's config, e.g. "
            f"state['config'].update({_config_hint(changed)}), or {fix}")
    raise CheckpointError(
        f"{field} '{path}': its weights do not fit the network its stored config describes "
        f"({_first_mismatch(expected, weights)})"
        + (f"; the closest fit changes {_config_hint(changed)}" if changed else "")
        + f"; the fields that shape the weights are {', '.join(ARCHITECTURE_FIELDS)}: save the checkpoint "
        f"again with the training run's config, or {fix}")


def fit_architecture(cfg: MRGConfig, weights: dict, sweeps: int = 3) -> tuple[dict, bool]:
    """({field: value} to change in ``cfg`` so MRGNet's parameter shapes fit ``weights``, exact?).

    Coordinate descent over ARCHITECTURE_FIELDS (a change is kept when fewer tensors mismatch),
    then changes that turn out unneeded are undone, so the answer names only the fields that
    differ. Networks are built on the meta device (no memory, ~20 ms each); widths are tried at
    the sizes that occur in the weights' shapes, which is where a width shows up.
    """
    target = _signature_of(weights)
    sizes = sorted({int(size) for shape in target.values() for size in shape if size > 0})
    cache: dict = {}

    def misfit(candidate: MRGConfig) -> float:
        key = tuple(getattr(candidate, name) for name in ARCHITECTURE_FIELDS)
        if key not in cache:
            try:
                check_config(candidate)
            except ValueError:
                cache[key] = float("inf")
            else:
                with torch.device("meta"):
                    signature = _signature_of(MRGNet(candidate).state_dict())
                cache[key] = sum(signature.get(name) != target.get(name) for name in set(signature) | set(target))
        return cache[key]

    current, best = cfg, misfit(cfg)
    for _ in range(sweeps):
        before = best
        for name, options in _candidates(cfg, sizes):
            for value in options:
                trial = dataclasses.replace(current, **{name: value})
                score = misfit(trial)
                if score < best:
                    current, best = trial, score
                if best == 0:
                    break
            if best == 0:
                break
        if best == 0 or best == before:
            break
    for name in ARCHITECTURE_FIELDS:  # undo changes the fit does not need
        if getattr(current, name) != getattr(cfg, name):
            trial = dataclasses.replace(current, **{name: getattr(cfg, name)})
            if misfit(trial) <= best:
                current = trial
    changed = {name: getattr(current, name) for name in ARCHITECTURE_FIELDS
               if getattr(current, name) != getattr(cfg, name)}
    return changed, best == 0


def _candidates(cfg: MRGConfig, sizes: list[int]):
    """(field, values to try) for every architecture field that can change parameter shapes."""
    for name in ARCHITECTURE_FIELDS:
        value = getattr(cfg, name)
        if isinstance(value, bool):
            yield name, [value, not value]
        elif isinstance(value, str):
            yield name, list(EMBEDDINGS)
        elif isinstance(value, int):
            yield name, sizes if name.endswith("_dim") else list(range(0 if name == "coarse_level" else 1, 9))
        # float fields (voxel_size, radius_factor, ...) scale geometry, not parameter shapes


def _is_weights(value) -> bool:
    return isinstance(value, dict) and bool(value) and all(isinstance(v, torch.Tensor) for v in value.values())


def _signature_of(weights: dict) -> dict:
    return {name: tuple(tensor.shape) for name, tensor in weights.items()}


def _first_mismatch(expected: dict, found: dict) -> str:
    for name in list(expected) + [n for n in found if n not in expected]:
        if name not in found:
            return f"it lacks '{name}'"
        if name not in expected:
            return f"it has an extra tensor '{name}'"
        if tuple(expected[name].shape) != tuple(found[name].shape):
            return (f"'{name}' is {tuple(found[name].shape)} in the file but {tuple(expected[name].shape)} "
                    "in the network")
    return "no tensor differs"


def _config_hint(values: dict) -> str:
    return ", ".join(f"{name}={value!r}" for name, value in values.items())
