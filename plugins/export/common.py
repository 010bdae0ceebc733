"""Helpers shared by the export stages: gathering every model's instances, instance names,
colours, the model mesh as exported.

The export stages take their ``registrations`` and ``model`` ports as fan-in lists, one entry
per model of the run, aligned (the i-th registrations are copies of the i-th model; see
mrg_pipeline/models.py). :func:`gather_instances` turns them into one list of J instances.
Instance ``j`` of model ``m`` is named ``<model name>_<k:02d>`` (``ur10_01``, ``ur5_01``: k
counts within the model) and instance ``j`` of the run gets colour ``instance_colors(J)[j]``,
so a robot has the same name and colour in instances.json, scene.glb, scene.xml, scene.mcap
and the pictures.
"""

from __future__ import annotations

import functools
import inspect
import struct

import numpy as np

from dataclasses import dataclass

from mrg_pipeline.artefacts import KinematicModel, Registrations, TriangleMesh

# matplotlib's "tab10" qualitative palette without its grey (the scan is drawn in grey) and
# without its red (red marks misses and false positives in the pictures): distinct hues
# that read on white paper and on Foxglove's dark background alike.
PALETTE = np.array([
    (0.122, 0.467, 0.706), (1.000, 0.498, 0.055), (0.173, 0.627, 0.173), (0.580, 0.404, 0.741),
    (0.549, 0.337, 0.294), (0.890, 0.467, 0.761), (0.737, 0.741, 0.133), (0.090, 0.745, 0.812),
])
ERROR_COLOR = (0.839, 0.153, 0.157)  # tab10 red: misses and false positives


def instance_names(model: TriangleMesh, count: int) -> list[str]:
    """``<model name>_01`` ... (the names of export_scene's instances.json)."""
    prefix = model.name or "model"
    return [f"{prefix}_{index + 1:02d}" for index in range(count)]


@dataclass
class PlacedInstances:
    """Every model's registered instances of a run, in one list.

    registrations: J instances (all models, in model order, then in each model's order).
    model_index:   (J,) int64 index into ``models`` of the model each instance is a copy of.
    names:         J instance names (``ur10_01``, ..., ``ur5_01``).
    models:        the run's models, as given.
    """

    registrations: Registrations
    model_index: np.ndarray
    names: list[str]
    models: list[TriangleMesh]

    def __len__(self) -> int:
        return len(self.registrations)

    def model_of(self, index: int) -> TriangleMesh:
        return self.models[int(self.model_index[index])]


def as_list(value) -> list:
    """A fan-in port's value as a list (a direct call with one artefact is a list of one)."""
    return list(value) if isinstance(value, (list, tuple)) else [value]


def gather_instances(stage_name: str, registrations, models) -> PlacedInstances:
    """Every model's instances in one list: from registrations that carry ``model_index`` (what
    resolve_models gathers), or from aligned per-model lists, concatenated model after model.
    Raises ValueError naming the mismatch."""
    registrations, models = as_list(registrations), as_list(models)
    model_names = [model.name or "model" for model in models]
    repeated = sorted({name for name in model_names if model_names.count(name) > 1})
    if repeated:
        raise ValueError(f"{stage_name}: several models are named {repeated}; give each model its own name "
                         "(input.model_name, or the model file stem)")
    if len(registrations) == 1 and registrations[0].model_index is not None:
        return _gathered(stage_name, registrations[0], models)
    if len(registrations) != len(models):
        raise ValueError(f"{stage_name}: {len(registrations)} registrations inputs for {len(models)} models; "
                         "wire one registrations source per model, in the same order as the model sources")
    model_index = np.concatenate([np.full(len(r), i, np.int64) for i, r in enumerate(registrations)]) \
        if registrations else np.zeros(0, np.int64)
    return _gathered(stage_name, Registrations.concatenate(registrations, model_index), models)


def _gathered(stage_name: str, registrations: Registrations, models: list) -> PlacedInstances:
    """Name the instances of registrations that carry their model_index (``<model>_<k>`` within each model)."""
    model_names = [model.name or "model" for model in models]
    if len(registrations) and registrations.model_index.max() >= len(models):
        raise ValueError(f"{stage_name}: registrations name model {int(registrations.model_index.max())} of "
                         f"{len(models)} models; wire every model the registrations were gathered from, in order")
    counts = [0] * len(models)
    names = []
    for index in registrations.model_index.tolist():
        counts[index] += 1
        names.append(f"{model_names[index]}_{counts[index]:02d}")
    return PlacedInstances(registrations, registrations.model_index.copy(), names, models)


def instance_colors(count: int) -> np.ndarray:
    """(count, 3) float64 RGB in [0, 1]; the palette repeats after 8 instances."""
    return PALETTE[np.arange(count) % len(PALETTE)]


def check_transforms(stage_name: str, transforms: np.ndarray, what: str = "registrations") -> None:
    """Raise a ValueError naming the rows of (J, 4, 4) ``transforms`` that are not finite."""
    if len(transforms) and not np.isfinite(transforms).all():
        bad = np.flatnonzero(~np.isfinite(transforms).reshape(len(transforms), -1).all(axis=1))
        raise ValueError(f"{stage_name}: {what} {bad.tolist()} have non-finite transforms; "
                         "the estimator or filter upstream produced invalid poses")


def export_mesh(model: TriangleMesh, max_faces: int) -> tuple[np.ndarray, np.ndarray]:
    """The model as a triangle mesh in model coordinates (origin folded in), at most ``max_faces``.

    Returns vertices (V, 3) float64 metres and faces (F, 3) int64. A model given as points
    (no faces) becomes its convex hull: simulators and viewers need a surface, and the hull
    is the conservative collision shape. A mesh above ``max_faces`` is simplified by quadric
    error decimation (open3d; deterministic) of the mesh with coincident vertices merged, which
    keeps the silhouette that viewers and collision checks need. Hull and decimation depend on the mesh alone, not on the scan, so
    they are computed once per mesh content and limit (``mrg_pipeline.cache.memoised``): every
    later scan of the same robot reuses them.
    """
    if max_faces < 4:
        raise ValueError(f"export: max faces ({max_faces}) must be at least 4 (a tetrahedron)")
    vertices = model.vertices.astype(np.float64) + model.origin
    faces = model.faces.astype(np.int64)
    if len(faces) == 0 and len(vertices) < 4:
        raise ValueError(f"export: model '{model.name}' has no faces and only {len(vertices)} points; "
                         "it has no surface to export")
    if len(faces) and len(faces) <= max_faces:
        return vertices, faces
    from mrg_pipeline.cache import memo_key, memoised

    key = memo_key(_surface_code_version(), str(int(max_faces)), str(vertices.shape), vertices.tobytes(),
                   str(faces.shape), faces.tobytes())
    mesh = memoised("export_mesh", key, lambda: dict(zip(("vertices", "faces"),
                                                         _surface(vertices, faces, max_faces))))
    return mesh["vertices"], mesh["faces"]


def _surface(vertices: np.ndarray, faces: np.ndarray, max_faces: int) -> tuple[np.ndarray, np.ndarray]:
    """export_mesh's work on float64 vertices and int64 faces: the hull of a point model, then decimation."""
    if len(faces) == 0:
        import trimesh  # local: only the point-model path needs it

        hull = trimesh.PointCloud(vertices).convex_hull
        vertices, faces = np.asarray(hull.vertices, np.float64), np.asarray(hull.faces, np.int64)
    if len(faces) > max_faces:
        import open3d as o3d  # local: heavy import, needed only for big meshes

        vertices, faces = _welded(vertices, faces)
        mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(vertices),
                                         o3d.utility.Vector3iVector(faces.astype(np.int32)))
        mesh = mesh.simplify_quadric_decimation(target_number_of_triangles=int(max_faces))
        vertices = np.asarray(mesh.vertices, np.float64)
        faces = np.asarray(mesh.triangles, np.int64)
    return vertices, faces


def _welded(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The mesh with the vertices at one position merged into one (in first-occurrence order).

    An STL file (read with process=False) holds one vertex per face corner, so its triangles share
    no vertex: quadric decimation cannot collapse an edge between them and keeps nearly all the
    corners (282 000 vertices for the UR10's 50 000 view faces instead of 25 000), which scene.mcap
    then carries for every instance. A mesh without repeated positions is returned as it is.
    """
    unique, first, inverse = np.unique(vertices, axis=0, return_index=True, return_inverse=True)
    if len(unique) == len(vertices):
        return vertices, faces
    order = np.argsort(first)  # the merged vertices in the order the file first names them
    rank = np.empty(len(order), np.int64)
    rank[order] = np.arange(len(order))
    return vertices[first[order]], rank[inverse.reshape(-1)][faces]


@functools.cache
def _surface_code_version() -> str:
    """What a memoised export_mesh result depends on besides its inputs: _surface's source and the
    versions of the libraries it calls (read from their metadata: importing open3d costs seconds)."""
    from importlib.metadata import PackageNotFoundError, version

    def installed(name: str) -> str:
        try:
            return version(name)
        except PackageNotFoundError:
            return "-"

    return "|".join([inspect.getsource(_surface), inspect.getsource(_welded), installed("open3d"), installed("trimesh"), np.__version__])


def stl_bytes(vertices: np.ndarray, faces: np.ndarray, header: str = "") -> bytes:
    """Binary STL of a triangle mesh: (V, 3) vertices in metres, (F, 3) faces.

    Facet normals are the unit cross products (zero for degenerate faces); coordinates are
    float32, the format's only type.
    """
    triangles = np.asarray(vertices, np.float64)[np.asarray(faces, np.int64)]  # (F, 3, 3)
    normals = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
    lengths = np.linalg.norm(normals, axis=1, keepdims=True)
    normals = np.divide(normals, lengths, out=np.zeros_like(normals), where=lengths > 0)
    record = np.dtype([("normal", "<f4", 3), ("vertices", "<f4", (3, 3)), ("attribute", "<u2")])
    packed = np.zeros(len(triangles), dtype=record)
    packed["normal"] = normals
    packed["vertices"] = triangles
    # The 80-byte header must not start with "solid": readers would take the file for ASCII STL.
    text = ("binary STL " + header).encode("ascii", "replace")[:80].ljust(80, b" ")
    return text + struct.pack("<I", len(triangles)) + packed.tobytes()


def sample_surface(vertices: np.ndarray, faces: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
    """``count`` area-weighted random points on a mesh, (count, 3) float64 in the vertices' frame.

    Without faces (a point model) or without area: a random subset of the vertices (all of
    them when there are fewer than ``count``).
    """
    vertices = np.asarray(vertices, np.float64)
    if len(faces):
        triangles = vertices[np.asarray(faces, np.int64)]
        edge_a, edge_b = triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0]
        areas = 0.5 * np.linalg.norm(np.cross(edge_a, edge_b), axis=1)
        if areas.sum() > 0 and count > 0:
            face = rng.choice(len(areas), size=count, p=areas / areas.sum())
            u, v = rng.random(count), rng.random(count)
            outside = u + v > 1.0  # fold into the triangle: uniform barycentric samples
            u[outside], v[outside] = 1.0 - u[outside], 1.0 - v[outside]
            return triangles[face, 0] + u[:, None] * edge_a[face] + v[:, None] * edge_b[face]
    if len(vertices) <= count:
        return vertices.copy()
    return vertices[np.sort(rng.choice(len(vertices), size=count, replace=False))]


# --- robots exported link by link --------------------------------------------------------------

@dataclass
class LinkedInstances:
    """The instances of a URDF model, exported link by link at their fitted configuration.

    model:           index into ``PlacedInstances.models`` of the model the kinematics belong to.
    rows:            (K,) int64 the placed instances of that model.
    kinematics:      the model's kinematic tree (links, joints, link meshes in their own frames).
    link_transforms: (K, L, 4, 4) float64 each link's world frame (the articulate stage's).
    joint_values:    (K, J) float64 every joint's value (rad, m; mimic followers from their leader,
                     0 for fixed joints), in ``kinematics.joint_names`` order.
    link_meshes:     L (vertices (V, 3) float64, faces (F, 3) int64) in the link's own frame; a link
                     without a mesh has (0, 3) arrays.
    """

    model: int
    rows: np.ndarray
    kinematics: KinematicModel
    link_transforms: np.ndarray
    joint_values: np.ndarray
    link_meshes: list[tuple[np.ndarray, np.ndarray]]

    def row_of(self) -> dict[int, int]:
        """Placed instance index -> row of this table."""
        return {int(row): k for k, row in enumerate(self.rows)}

    def local_transforms(self, k: int, base: np.ndarray) -> np.ndarray:
        """(L, 4, 4) row ``k``'s link frames each in its parent link's frame, the root link's in the
        instance's frame ``base`` (4, 4) world (the identity, up to rounding of the fit's frames)."""
        frames = self.link_transforms[k]
        kinematics = self.kinematics
        local = np.linalg.inv(base) @ frames
        local[kinematics.joint_child] = np.linalg.inv(frames[kinematics.joint_parent]) @ frames[kinematics.joint_child]
        return local

    def link_parent(self) -> np.ndarray:
        """(L,) int64 each link's parent link, -1 for the root."""
        parent = np.full(len(self.kinematics.link_names), -1, np.int64)
        parent[self.kinematics.joint_child] = self.kinematics.joint_parent
        return parent


def linked_instances(stage_name: str, placed: PlacedInstances, articulations, kinematics) -> LinkedInstances | None:
    """The instances to export link by link: those of the model ``kinematics`` belongs to, when the
    run has a URDF model and the articulate stage's ``articulations``; None otherwise (every
    instance is then exported rigid, as a mesh model's are). Raises ValueError on mismatched inputs."""
    if articulations is None or kinematics is None or not kinematics.articulated or not articulations.link_names:
        return None
    if len(articulations) != len(placed):
        raise ValueError(f"{stage_name}: articulations has {len(articulations)} rows for {len(placed)} instances; "
                         "wire the articulate node that read these registrations")
    if list(articulations.link_names) != list(kinematics.link_names):
        raise ValueError(f"{stage_name}: the articulations' links {articulations.link_names[:3]}... are not the "
                         f"kinematic model's {kinematics.link_names[:3]}...; wire the kinematics node the articulate "
                         "node read")
    names = [m.name or "model" for m in placed.models]
    model = names.index(kinematics.name) if kinematics.name in names else (0 if len(names) == 1 else -1)
    if model < 0:
        raise ValueError(f"{stage_name}: the kinematic model '{kinematics.name}' is none of the run's models "
                         f"{names}; give the URDF the name of its model (input.model_name)")
    rows = np.flatnonzero(placed.model_index == model).astype(np.int64)
    actuated = kinematics.actuated
    missing = [kinematics.joint_names[j] for j in actuated
               if kinematics.joint_names[j] not in articulations.joint_names]
    if missing:
        raise ValueError(f"{stage_name}: the articulations have no value of joints {missing}; wire the kinematics "
                         "node the articulate node read")
    order = [list(articulations.joint_names).index(kinematics.joint_names[j]) for j in actuated]
    values = np.zeros((len(rows), len(kinematics.joint_names)))
    values[:, actuated] = articulations.joints[rows][:, order]
    for j, leader in enumerate(kinematics.joint_mimic):  # a handful of joints; tree order
        if leader >= 0 and kinematics.joint_types[j] != "fixed":
            values[:, j] = kinematics.mimic_multiplier[j] * values[:, leader] + kinematics.mimic_offset[j]
    return LinkedInstances(model, rows, kinematics, articulations.link_transforms[rows], values,
                           link_meshes(kinematics))


def link_meshes(kinematics) -> list[tuple[np.ndarray, np.ndarray]]:
    """Each link's mesh in its own frame: L (vertices (V, 3) float64, faces (F, 3) int64)."""
    vertices = kinematics.vertices.astype(np.float64)
    faces = kinematics.faces.astype(np.int64)
    face_link = kinematics.vertex_link[faces[:, 0]] if len(faces) else np.zeros(0, np.int64)
    meshes = []
    for link in range(len(kinematics.link_names)):  # a loop over links (a dozen), each vectorised
        own = np.flatnonzero(kinematics.vertex_link == link)
        index = np.full(len(vertices), -1, np.int64)
        index[own] = np.arange(len(own))
        meshes.append((vertices[own], index[faces[face_link == link]].reshape(-1, 3)))
    return meshes


def decimated_link_meshes(meshes: list[tuple[np.ndarray, np.ndarray]], max_faces: int,
                          names: list[str]) -> list[tuple[np.ndarray, np.ndarray]]:
    """The link meshes with at most ``max_faces`` faces in all, each link its share of them."""
    total = sum(len(f) for _, f in meshes)
    out = []
    for (vertices, faces), name in zip(meshes, names):
        if len(faces) == 0 or total <= max_faces:
            out.append((vertices, faces))
            continue
        budget = max(int(max_faces * len(faces) / total), 4)
        out.append(export_mesh(TriangleMesh(vertices, faces, name=name), budget))
    return out


def file_safe(name: str) -> str:
    """A name as a file name component: letters, digits, ``-``, ``_`` and ``.`` kept, the rest ``_``."""
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name) or "_"
