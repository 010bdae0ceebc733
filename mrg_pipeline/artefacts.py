"""Artefact types: the typed values that flow between stages.

Every artefact is a plain dataclass of numpy arrays (plus a few scalars and
strings). Units are metres and radians throughout. Each type has exactly one
MCAP codec (``mrg_pipeline.codecs``), so every cached artefact can be read
back by type, by downstream tools, without running the stage that made it.

Points are stored in float32 *relative to* ``origin`` (float64), so that
georeferenced scans (coordinates around 1e6 m) keep millimetre precision:
world coordinates are ``points + origin``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np


def _as_array(name: str, value, dtype, shape_tail: tuple[int, ...] | None, owner: str):
    """Return ``value`` as a C-contiguous array of ``dtype``, checking its trailing shape."""
    array = np.ascontiguousarray(np.asarray(value), dtype=dtype)
    if shape_tail is not None:
        ndim = 1 + len(shape_tail)
        if array.ndim != ndim or tuple(array.shape[1:]) != shape_tail:
            expected = "(N" + "".join(f", {d}" for d in shape_tail) + ")"
            raise ValueError(f"{owner}.{name} must have shape {expected}, got {array.shape}")
    return array


def _as_colors(value) -> np.ndarray:
    """PointCloud colours as uint8, refusing values a plain cast would silently wreck: 0-1 floats
    (all black after the cast), values past 255 (wrapped round) and NaN."""
    array = np.asarray(value)
    if array.dtype != np.uint8 and array.size:
        if not np.issubdtype(array.dtype, np.number) or np.issubdtype(array.dtype, np.complexfloating):
            raise ValueError(f"PointCloud.colors must be numbers (uint8 RGB 0-255), got dtype {array.dtype}")
        if not np.isfinite(array).all():
            raise ValueError("PointCloud.colors must be RGB values in 0-255, got NaN or Inf")
        if array.min() < 0 or array.max() > 255:
            raise ValueError(f"PointCloud.colors must be RGB values in 0-255, got values in [{array.min()}, "
                             f"{array.max()}]; scale 16-bit colours by 1/257")
        if array.max() <= 1 and (array != np.round(array)).any():
            raise ValueError("PointCloud.colors must be RGB values in 0-255, got fractions in [0, 1]; "
                             "multiply them by 255")
        array = np.round(array)
    return _as_array("colors", array, np.uint8, (3,), "PointCloud")


def _check_rows(owner: str, count: int, **arrays) -> None:
    for name, array in arrays.items():
        if array is not None and len(array) != count:
            raise ValueError(
                f"{owner}.{name} has {len(array)} rows but {owner} has {count}; "
                "every per-element array must have one row per element"
            )


class Artefact:
    """Marker base class; subclasses are dataclasses."""

    def nbytes(self) -> int:
        total = 0
        for f in fields(self):  # type: ignore[arg-type]
            value = getattr(self, f.name)
            if isinstance(value, np.ndarray):
                total += value.nbytes
        return total


@dataclass(eq=False)
class PointCloud(Artefact):
    """A point cloud.

    points:  (N, 3) float32, metres, relative to ``origin``.
    normals: (N, 3) float32 unit vectors, or None.
    colors:  (N, 3) uint8 RGB, or None.
    labels:  (N,) int32 per-point label (instance index, -1 for background), or None.
    origin:  (3,) float64, metres: world coordinates are ``points + origin``.
    """

    points: np.ndarray
    normals: np.ndarray | None = None
    colors: np.ndarray | None = None
    labels: np.ndarray | None = None
    origin: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        self.points = _as_array("points", self.points, np.float32, (3,), "PointCloud")
        if self.normals is not None:
            self.normals = _as_array("normals", self.normals, np.float32, (3,), "PointCloud")
        if self.colors is not None:
            self.colors = _as_colors(self.colors)
        if self.labels is not None:
            self.labels = _as_array("labels", self.labels, np.int32, None, "PointCloud").reshape(-1)
        self.origin = np.asarray(self.origin, dtype=np.float64).reshape(3)
        _check_rows("PointCloud", len(self.points), normals=self.normals, colors=self.colors, labels=self.labels)

    def __len__(self) -> int:
        return len(self.points)

    def world_points(self) -> np.ndarray:
        """(N, 3) float64 world coordinates."""
        return self.points.astype(np.float64) + self.origin

    def subset(self, index: np.ndarray) -> "PointCloud":
        """A new cloud with the rows selected by ``index`` (bool mask or integer indices)."""
        pick = lambda a: None if a is None else a[index]  # noqa: E731
        return PointCloud(self.points[index], pick(self.normals), pick(self.colors), pick(self.labels), self.origin.copy())


@dataclass(eq=False)
class TriangleMesh(Artefact):
    """A triangle mesh (a robot CAD model).

    vertices: (V, 3) float32, metres, relative to ``origin``.
    faces:    (F, 3) int32 vertex indices; (0, 3) when the model was given as a point cloud.
    origin:   (3,) float64, metres.
    name:     model name used for instance names in exports (e.g. ``ur10``).
    """

    vertices: np.ndarray
    faces: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.int32))
    origin: np.ndarray = field(default_factory=lambda: np.zeros(3))
    name: str = "model"

    def __post_init__(self) -> None:
        self.vertices = _as_array("vertices", self.vertices, np.float32, (3,), "TriangleMesh")
        self.faces = _as_array("faces", self.faces, np.int32, (3,), "TriangleMesh")
        self.origin = np.asarray(self.origin, dtype=np.float64).reshape(3)
        if len(self.faces) and (self.faces.min() < 0 or self.faces.max() >= len(self.vertices)):
            raise ValueError(
                f"TriangleMesh.faces index vertices outside [0, {len(self.vertices)}); the mesh file is corrupt"
            )


@dataclass(eq=False)
class Features(Artefact):
    """Per-point descriptors.

    descriptors: (N, D) float32, one row per point of the cloud they describe.
    """

    descriptors: np.ndarray

    def __post_init__(self) -> None:
        self.descriptors = np.ascontiguousarray(self.descriptors, dtype=np.float32)
        if self.descriptors.ndim != 2:
            raise ValueError(f"Features.descriptors must be (N, D), got {self.descriptors.shape}")


@dataclass(eq=False)
class Correspondences(Artefact):
    """Putative point correspondences between a model cloud (the CAD model) and a scene cloud (the scan).

    model_rows: (C,) int64 row in the model cloud.
    scene_rows: (C,) int64 row in the scene cloud.
    score:        (C,) float32 matching confidence in [0, 1] (higher is better).
    """

    model_rows: np.ndarray
    scene_rows: np.ndarray
    score: np.ndarray

    def __post_init__(self) -> None:
        self.model_rows = np.ascontiguousarray(self.model_rows, dtype=np.int64).reshape(-1)
        self.scene_rows = np.ascontiguousarray(self.scene_rows, dtype=np.int64).reshape(-1)
        self.score = np.ascontiguousarray(self.score, dtype=np.float32).reshape(-1)
        _check_rows("Correspondences", len(self.model_rows), scene_rows=self.scene_rows, score=self.score)

    def __len__(self) -> int:
        return len(self.model_rows)


def _check_transforms(owner: str, transforms) -> np.ndarray:
    array = np.ascontiguousarray(transforms, dtype=np.float64)
    if array.size == 0:
        return array.reshape(0, 4, 4)
    if array.ndim != 3 or array.shape[1:] != (4, 4):
        raise ValueError(f"{owner}.transforms must have shape (J, 4, 4), got {array.shape}")
    return array


@dataclass(eq=False)
class InstanceHypotheses(Artefact):
    """Candidate instance poses from an estimator, before filtering.

    transforms:     (H, 4, 4) float64 model-to-scene rigid transforms (x_scene = R x_model + t).
    scores:         (H,) float64 estimator confidence (higher is better).
    inlier_counts:  (H,) int64 correspondences supporting each hypothesis.
    """

    transforms: np.ndarray
    scores: np.ndarray
    inlier_counts: np.ndarray

    def __post_init__(self) -> None:
        self.transforms = _check_transforms("InstanceHypotheses", self.transforms)
        self.scores = np.ascontiguousarray(self.scores, dtype=np.float64).reshape(-1)
        self.inlier_counts = np.ascontiguousarray(self.inlier_counts, dtype=np.int64).reshape(-1)
        _check_rows("InstanceHypotheses", len(self.transforms), scores=self.scores, inlier_counts=self.inlier_counts)

    def __len__(self) -> int:
        return len(self.transforms)


@dataclass(eq=False)
class Registrations(Artefact):
    """Final registered instances.

    transforms:    (J, 4, 4) float64 model-to-scene rigid transforms, in the scene's
                   world frame (origin already applied).
    scores:        (J,) float64 confidence in [0, 1].
    overlap:       (J,) float64 fraction of model points within the inlier distance of the scene.
    rmse:          (J,) float64 metres, RMS distance of the inlier pairs.
    inlier_counts: (J,) int64 number of inlier model points.
    model_index:   (J,) int64 which of the run's models each instance is (an index into the
                   run's model list), for registrations gathering several models; None when
                   all are of one model.
    """

    transforms: np.ndarray
    scores: np.ndarray
    overlap: np.ndarray
    rmse: np.ndarray
    inlier_counts: np.ndarray
    model_index: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.transforms = _check_transforms("Registrations", self.transforms)
        self.scores = np.ascontiguousarray(self.scores, dtype=np.float64).reshape(-1)
        self.overlap = np.ascontiguousarray(self.overlap, dtype=np.float64).reshape(-1)
        self.rmse = np.ascontiguousarray(self.rmse, dtype=np.float64).reshape(-1)
        self.inlier_counts = np.ascontiguousarray(self.inlier_counts, dtype=np.int64).reshape(-1)
        _check_rows(
            "Registrations", len(self.transforms),
            scores=self.scores, overlap=self.overlap, rmse=self.rmse, inlier_counts=self.inlier_counts,
        )
        if self.model_index is not None:
            self.model_index = np.ascontiguousarray(self.model_index, dtype=np.int64).reshape(-1)
            _check_rows("Registrations", len(self.transforms), model_index=self.model_index)
            if len(self.model_index) and self.model_index.min() < 0:
                raise ValueError("Registrations: model_index must be >= 0 (an index into the run's models)")

    def __len__(self) -> int:
        return len(self.transforms)

    @staticmethod
    def empty() -> "Registrations":
        return Registrations(np.zeros((0, 4, 4)), np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0, np.int64))

    @staticmethod
    def concatenate(parts: "list[Registrations]", model_index: np.ndarray | None = None) -> "Registrations":
        """The instances of ``parts`` in order, as one Registrations (with ``model_index`` if given)."""
        if not parts:
            return Registrations(np.zeros((0, 4, 4)), np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0, np.int64),
                                 model_index=model_index)
        return Registrations(
            np.concatenate([p.transforms for p in parts]), np.concatenate([p.scores for p in parts]),
            np.concatenate([p.overlap for p in parts]), np.concatenate([p.rmse for p in parts]),
            np.concatenate([p.inlier_counts for p in parts]), model_index=model_index)


@dataclass(eq=False)
class GroundTruth(Artefact):
    """Known instance poses of a scene (synthetic scenes, annotated benchmarks).

    transforms:       (G, 4, 4) float64 model-to-scene transforms, world frame.
    visible_fraction: (G,) float64 in [0, 1], fraction of each instance's surface observed.
    known:            False when the scene comes without ground truth (then G = 0 and
                      no metrics are computed).
    model_names:      (G,) list of str, the model each instance is a copy of, for scenes with
                      several target models; None when every instance is of the one model.
    """

    transforms: np.ndarray
    visible_fraction: np.ndarray
    known: bool = True
    model_names: list[str] | None = None

    def __post_init__(self) -> None:
        self.transforms = _check_transforms("GroundTruth", self.transforms)
        self.visible_fraction = np.ascontiguousarray(self.visible_fraction, dtype=np.float64).reshape(-1)
        _check_rows("GroundTruth", len(self.transforms), visible_fraction=self.visible_fraction)
        if self.model_names is not None:
            self.model_names = [str(name) for name in self.model_names]
            if len(self.model_names) != len(self.transforms):
                raise ValueError(f"GroundTruth: {len(self.model_names)} model_names for "
                                 f"{len(self.transforms)} instances; give one name per instance")

    def target_rows(self, model_names: list[str]) -> np.ndarray:
        """(G',) int64 rows of the instances of the given models: every row when the ground
        truth does not name models. Raises ValueError when it names models and none of these."""
        if self.model_names is None:
            return np.arange(len(self), dtype=np.int64)
        rows = np.flatnonzero(np.isin(np.array(self.model_names, dtype=object), list(model_names)))
        if len(rows) == 0 and len(self) and not set(model_names) & set(self.model_names):
            raise ValueError(f"ground truth names the models {sorted(set(self.model_names))}, none of the run's "
                             f"{sorted(set(model_names))}; name the run's models as the ground truth does "
                             "(input.model_name)")
        return rows.astype(np.int64)

    def __len__(self) -> int:
        return len(self.transforms)

    @staticmethod
    def unknown() -> "GroundTruth":
        return GroundTruth(np.zeros((0, 4, 4)), np.zeros(0), known=False)


@dataclass(eq=False)
class Metrics(Artefact):
    """Evaluation of registrations against ground truth.

    scalars:                  name -> value (recall, precision, f1, counts, ...).
    rotation_error_deg:       (J,) float64 per prediction, against its matched ground truth, or
                              the nearest one (by TE) when unmatched; NaN when there is none.
    translation_error_m:      (J,) float64 per prediction, same convention.
    matched_ground_truth:     (J,) int64 index of the ground-truth instance each prediction
                              is matched to one-to-one, -1 for a false positive.
    """

    scalars: dict[str, float]
    rotation_error_deg: np.ndarray
    translation_error_m: np.ndarray
    matched_ground_truth: np.ndarray

    def __post_init__(self) -> None:
        self.scalars = {str(k): float(v) for k, v in self.scalars.items()}
        self.rotation_error_deg = np.ascontiguousarray(self.rotation_error_deg, dtype=np.float64).reshape(-1)
        self.translation_error_m = np.ascontiguousarray(self.translation_error_m, dtype=np.float64).reshape(-1)
        self.matched_ground_truth = np.ascontiguousarray(self.matched_ground_truth, dtype=np.int64).reshape(-1)


@dataclass(eq=False)
class FileBundle(Artefact):
    """Files a stage produces for the user (exports). The runner writes them into the run
    directory, atomically, also when the stage itself came from the cache.

    files: file name (relative, no directories) -> content bytes.
    """

    files: dict[str, bytes]

    def __post_init__(self) -> None:
        for name in self.files:
            if "/" in name or "\\" in name or name in ("", ".", ".."):
                raise ValueError(f"FileBundle file name {name!r} must be a plain file name")
            if not isinstance(self.files[name], (bytes, bytearray)):
                raise TypeError(f"FileBundle file {name!r} must be bytes")


@dataclass(eq=False)
class NetworkWeights(Artefact):
    """Trained weights of a network with the config that rebuilds it (a learned stage's model).

    tensors:  parameter name -> array, in the network's state_dict order (float32 weights,
              int64 counters such as batch-norm step counts).
    config:   the network's configuration, field -> primitive (for MRG: ``MRGConfig`` as a dict).
    metadata: provenance, name -> primitive (``source``: the checkpoint file or training run,
              ``step``: optimiser steps, ``sha256``: digest of names, shapes, dtypes and bytes).
    """

    tensors: dict[str, np.ndarray]
    config: dict
    metadata: dict

    def __post_init__(self) -> None:
        for name, value in self.tensors.items():
            if not isinstance(value, np.ndarray):
                raise TypeError(f"NetworkWeights tensor {name!r} must be a numpy array, got {type(value).__name__}")
        self.metadata = dict(self.metadata)
        self.metadata.setdefault("sha256", self.digest())

    def digest(self) -> str:
        """sha256 over the tensors (names, dtypes, shapes, bytes) and the config."""
        import hashlib
        import json

        hasher = hashlib.sha256(json.dumps(self.config, sort_keys=True, default=str).encode())
        for name, value in self.tensors.items():
            hasher.update(f"{name}:{value.dtype.str}:{value.shape}".encode())
            hasher.update(np.ascontiguousarray(value).tobytes())
        return hasher.hexdigest()

    def nbytes(self) -> int:
        return sum(value.nbytes for value in self.tensors.values())


def _names(owner: str, name: str, value, count: int | None = None) -> list[str]:
    names = [str(v) for v in (value or [])]
    if count is not None and len(names) != count:
        raise ValueError(f"{owner}.{name} has {len(names)} entries for {count} rows; give one per row")
    return names


@dataclass(eq=False)
class KinematicModel(Artefact):
    """A robot's kinematic tree (from a URDF) with its links' surfaces, for articulated fitting.

    A model given as a plain mesh has no kinematics: no links and no joints (:meth:`none`).

    name:             model name, as the rigid model's ``TriangleMesh.name``.
    link_names:       (L,) str; link 0 is the root, the frame of the rigid model.
    joint_names:      (J,) str in tree order: a joint's parent link is the root or an earlier joint's child.
    joint_types:      (J,) str: ``revolute``, ``continuous``, ``prismatic`` or ``fixed``.
    joint_parent:     (J,) int64 parent link index.
    joint_child:      (J,) int64 child link index.
    joint_origins:    (J, 4, 4) float64 the child link's frame in the parent's at q = 0.
    joint_axes:       (J, 3) float64 unit axis in the joint (child) frame.
    joint_limits:     (J, 2) float64 lower, upper (rad, or m for prismatic); -inf, inf when unlimited.
    joint_mimic:      (J,) int64 index of the joint this one follows, -1 for none
                      (q_j = mimic_multiplier_j * q_mimic + mimic_offset_j).
    mimic_multiplier: (J,) float64.
    mimic_offset:     (J,) float64.
    nominal:          (J,) float64 the configuration the rigid model was built at.
    vertices:         (V, 3) float32 link meshes, each vertex in its own link's frame, metres.
    faces:            (F, 3) int32 vertex indices.
    vertex_link:      (V,) int32 link index of each vertex.
    samples:          (P, 3) float32 surface samples in their link's frame, metres.
    sample_normals:   (P, 3) float32 outward unit normals, link frame.
    sample_link:      (P,) int32 link index of each sample.
    """

    name: str
    link_names: list[str]
    joint_names: list[str]
    joint_types: list[str]
    joint_parent: np.ndarray
    joint_child: np.ndarray
    joint_origins: np.ndarray
    joint_axes: np.ndarray
    joint_limits: np.ndarray
    joint_mimic: np.ndarray
    mimic_multiplier: np.ndarray
    mimic_offset: np.ndarray
    nominal: np.ndarray
    vertices: np.ndarray
    faces: np.ndarray
    vertex_link: np.ndarray
    samples: np.ndarray
    sample_normals: np.ndarray
    sample_link: np.ndarray

    JOINT_TYPES = ("revolute", "continuous", "prismatic", "fixed")

    def __post_init__(self) -> None:
        owner = "KinematicModel"
        self.name = str(self.name)
        self.link_names = _names(owner, "link_names", self.link_names)
        self.joint_names = _names(owner, "joint_names", self.joint_names)
        count = len(self.joint_names)
        self.joint_types = _names(owner, "joint_types", self.joint_types, count)
        bad = sorted(set(self.joint_types) - set(self.JOINT_TYPES))
        if bad:
            raise ValueError(f"{owner}.joint_types {bad} unknown; use {', '.join(self.JOINT_TYPES)}")
        as_int = lambda v: np.ascontiguousarray(v, dtype=np.int64).reshape(-1)  # noqa: E731
        as_float = lambda v: np.ascontiguousarray(v, dtype=np.float64).reshape(-1)  # noqa: E731
        self.joint_parent, self.joint_child, self.joint_mimic = (
            as_int(self.joint_parent), as_int(self.joint_child), as_int(self.joint_mimic))
        self.mimic_multiplier, self.mimic_offset, self.nominal = (
            as_float(self.mimic_multiplier), as_float(self.mimic_offset), as_float(self.nominal))
        self.joint_origins = np.ascontiguousarray(self.joint_origins, dtype=np.float64).reshape(count, 4, 4)
        self.joint_axes = _as_array("joint_axes", np.reshape(self.joint_axes, (count, 3)), np.float64, (3,), owner)
        self.joint_limits = _as_array("joint_limits", np.reshape(self.joint_limits, (count, 2)), np.float64, (2,),
                                      owner)
        _check_rows(owner, count, joint_parent=self.joint_parent, joint_child=self.joint_child,
                    joint_mimic=self.joint_mimic, mimic_multiplier=self.mimic_multiplier,
                    mimic_offset=self.mimic_offset, nominal=self.nominal)
        self.vertices = _as_array("vertices", self.vertices, np.float32, (3,), owner)
        self.faces = _as_array("faces", self.faces, np.int32, (3,), owner)
        self.vertex_link = _as_array("vertex_link", self.vertex_link, np.int32, None, owner).reshape(-1)
        self.samples = _as_array("samples", self.samples, np.float32, (3,), owner)
        self.sample_normals = _as_array("sample_normals", self.sample_normals, np.float32, (3,), owner)
        self.sample_link = _as_array("sample_link", self.sample_link, np.int32, None, owner).reshape(-1)
        _check_rows(owner, len(self.vertices), vertex_link=self.vertex_link)
        _check_rows(owner, len(self.samples), sample_normals=self.sample_normals, sample_link=self.sample_link)
        links = len(self.link_names)
        for name, index in (("joint_parent", self.joint_parent), ("joint_child", self.joint_child),
                            ("vertex_link", self.vertex_link), ("sample_link", self.sample_link)):
            if len(index) and (index.min() < 0 or index.max() >= links):
                raise ValueError(f"{owner}.{name} indexes links outside [0, {links})")
        if len(self.joint_mimic) and (self.joint_mimic.min() < -1 or self.joint_mimic.max() >= count):
            raise ValueError(f"{owner}.joint_mimic indexes joints outside [-1, {count})")
        if len(self.faces) and (self.faces.min() < 0 or self.faces.max() >= len(self.vertices)):
            raise ValueError(f"{owner}.faces index vertices outside [0, {len(self.vertices)})")

    @property
    def articulated(self) -> bool:
        """True when the model has at least one joint that moves on its own."""
        return bool(len(self.actuated))

    @property
    def actuated(self) -> np.ndarray:
        """(A,) int64 indices of the joints with their own value (not fixed, not mimicking another)."""
        moving = np.array([t != "fixed" for t in self.joint_types], bool)
        return np.flatnonzero(moving & (self.joint_mimic < 0)).astype(np.int64)

    @staticmethod
    def none(name: str = "model") -> "KinematicModel":
        """The kinematic model of a rigid mesh: no links, no joints."""
        z = np.zeros
        return KinematicModel(name, [], [], [], z(0, np.int64), z(0, np.int64), z((0, 4, 4)), z((0, 3)), z((0, 2)),
                              z(0, np.int64), z(0), z(0), z(0), z((0, 3)), z((0, 3), np.int32), z(0, np.int32),
                              z((0, 3)), z((0, 3)), z(0, np.int32))


@dataclass(eq=False)
class Articulations(Artefact):
    """Each registered instance's fitted joint configuration (the ``articulate`` stage).

    Rows follow the Registrations they were fitted to; columns the kinematic model's actuated
    joints and its links (none for a rigid mesh model).

    joint_names:     (A,) str, the actuated joints.
    link_names:      (L,) str.
    joints:          (I, A) float64 fitted q (rad, or m for prismatic); the nominal q where not fitted.
    link_transforms: (I, L, 4, 4) float64 each link's frame in the scene's world frame.
    link_rms:        (I, L) float64 metres, RMS distance of the scan points a link explains; NaN without any.
    link_points:     (I, L) int64 number of scan points each link explains.
    confidence:      (I,) float64 in [0, 1]: share of the instance's near scan points that the fitted
                     model explains closely.
    fitted:          (I,) bool, False where the instance keeps its rigid pose.
    status:          (I,) str, ``fitted`` or why the rigid pose was kept.
    model_index:     (I,) int64 the run's model of each instance (as Registrations.model_index), or None.
    """

    joint_names: list[str]
    link_names: list[str]
    joints: np.ndarray
    link_transforms: np.ndarray
    link_rms: np.ndarray
    link_points: np.ndarray
    confidence: np.ndarray
    fitted: np.ndarray
    status: list[str]
    model_index: np.ndarray | None = None

    def __post_init__(self) -> None:
        owner = "Articulations"
        self.joint_names = _names(owner, "joint_names", self.joint_names)
        self.link_names = _names(owner, "link_names", self.link_names)
        self.confidence = np.ascontiguousarray(self.confidence, dtype=np.float64).reshape(-1)
        count, joints, links = len(self.confidence), len(self.joint_names), len(self.link_names)
        self.joints = np.ascontiguousarray(self.joints, dtype=np.float64).reshape(count, joints)
        self.link_transforms = np.ascontiguousarray(self.link_transforms, dtype=np.float64).reshape(count, links, 4, 4)
        self.link_rms = np.ascontiguousarray(self.link_rms, dtype=np.float64).reshape(count, links)
        self.link_points = np.ascontiguousarray(self.link_points, dtype=np.int64).reshape(count, links)
        self.fitted = np.ascontiguousarray(self.fitted, dtype=bool).reshape(-1)
        self.status = _names(owner, "status", self.status, count)
        _check_rows(owner, count, fitted=self.fitted)
        if self.model_index is not None:
            self.model_index = np.ascontiguousarray(self.model_index, dtype=np.int64).reshape(-1)
            _check_rows(owner, count, model_index=self.model_index)

    def __len__(self) -> int:
        return len(self.confidence)


ARTEFACT_TYPES: dict[str, type[Artefact]] = {
    cls.__name__: cls
    for cls in (
        PointCloud, TriangleMesh, Features, Correspondences, InstanceHypotheses,
        Registrations, GroundTruth, Metrics, FileBundle, NetworkWeights, KinematicModel, Articulations,
    )
}
