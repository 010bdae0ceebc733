"""Stage ``export_scene``: the registered instances as files a user or a downstream tool opens.

Files of the bundle (all coordinates in the scan's world frame, metres):

``instances.json``
    The stable contract for downstream tools::

        {"units": "m", "model": "<config.model_path>",
         "models": [{"name": "ur10", "path": "<path>"}, ...],
         "instances": [{"T": [[r00, r01, r02, tx], ..., [0, 0, 0, 1]], "score": 0.93,
                        "name": "ur10_01", "model": "ur10", "overlap": 0.71, "rmse": 0.004,
                        "inlier_count": 812}, ...]}

    ``T`` maps model coordinates to scene coordinates (``x_scene = R x_model + t``), floats
    at full double precision; ``T`` and ``score`` are always the first two keys of an
    instance, the others are extras. ``model`` (top level) is the path of the first model,
    ``models`` lists every model of the run with its path ("" when it has none, e.g. the demo)
    and each instance names its model. Non-finite numbers are written as ``null`` so that the
    file is strict JSON. No instance: ``"instances": []``.
``instances.csv``
    One row per instance for spreadsheets: ``name, model, x_m, y_m, z_m, roll_deg, pitch_deg,
    yaw_deg, qx, qy, qz, qw, score`` with ``R = Rz(yaw) Ry(pitch) Rx(roll)`` and the unit
    quaternion (x, y, z, w), w >= 0.
``scene.glb``
    glTF binary: one node per instance named ``<model name>_01``, ``_02``, ... whose node
    matrix is ``T`` (each model's mesh, or its points when it has no faces, is stored once
    and shared by its instances), and a node ``residual_scan`` with (a subsample of) the residual scan
    as a point cloud. An instance of a URDF model with the articulate stage's fit has no mesh of its
    own but the kinematic tree below it: a node ``<instance>/<link>`` per link, the child of its
    parent link's node (the root link's of the instance node), whose matrix is the link's frame in
    its parent's at the fitted configuration, so its world matrix is the fit's link frame; each
    link's mesh is stored once (``<model>/<link>``) and shared by the instances. glTF's Y-up
    convention is *not* applied: node matrices equal ``T``
    exactly, so a Z-up scan shows lying on its side in Y-up viewers.
``residual.ply``
    Binary little-endian PLY of every scan point (full resolution) farther than
    ``residual_distance`` from all placed instances: what the registrations do not explain
    (missed robots, clutter, fixtures). World coordinates, as double when the scan has a
    non-zero origin (georeferenced scans), else float; normals and colours when the scan
    has them.
"""

from __future__ import annotations

import csv
import io
import json
import math
import struct
from dataclasses import dataclass
from typing import Any, Optional

import numpy as np

from mrg_pipeline.artefacts import Articulations, FileBundle, KinematicModel, PointCloud, Registrations, TriangleMesh
from mrg_pipeline.geometry import make_transform, rotation_to_euler_xyz_deg, rotation_to_quaternion
from mrg_pipeline.registry import stage

from .common import LinkedInstances, PlacedInstances, check_transforms, gather_instances, linked_instances

RESIDUAL_NODE = "residual_scan"


@dataclass
class ExportConfig:
    # Written verbatim into instances.json so downstream tools can load the CAD model the
    # poses refer to; the stage never reads it (the mesh comes in through the model port).
    # Optional because the conf interpolates it from the input node, which is null for the
    # built-in demo; None is written as "" so "model" is always a string.
    # With several models (mrg_pipeline/models.py): a list, one path per model, in model order.
    model_path: Optional[Any] = None
    # A scan point farther than this from every placed instance (metres) is residual.
    # 3 cm: above scanner noise plus model/as-built deviation, below the size of a fixture.
    residual_distance: float = 0.03
    # Spacing of the points sampled on the model surface for the residual distance (metres).
    # The nearest-sample distance overestimates the true surface distance by up to about
    # this much, small against residual_distance.
    surface_spacing: float = 0.005
    # Upper bound on the surface samples, so a huge model cannot exhaust memory.
    max_surface_samples: int = 2_000_000
    # The residual cloud in scene.glb is randomly subsampled to at most this many points:
    # viewers choke on multi-million point GLBs. residual.ply always has every point.
    max_glb_points: int = 200_000
    # Seed of the surface sampling and of the GLB subsample (exports are reproducible).
    seed: int = 0


@stage(
    "export_scene",
    version="1",
    inputs={"registrations": Registrations, "scene": PointCloud, "model": TriangleMesh,
            "articulations": Articulations, "kinematics": KinematicModel},
    outputs={"files": FileBundle},
    config=ExportConfig,
    fan_in=("registrations", "model"),
    optional_inputs=("articulations", "kinematics"),
)
def export_scene(config: ExportConfig, registrations: list[Registrations], scene: PointCloud,
                 model: list[TriangleMesh], articulations: Articulations | None = None,
                 kinematics: KinematicModel | None = None) -> dict:
    """Write instances.json, instances.csv, scene.glb and residual.ply for the registered instances.

    registrations: per model, its world-frame model-to-scene poses with scores; scene: the raw
    input scan (N points); model: the CAD models the poses refer to, aligned with
    registrations. Optional: the articulate stage's ``articulations`` (instances.json's joints) and,
    with them, the URDF model's ``kinematics`` (scene.glb's links). Returns ``{"files": FileBundle}``.
    """
    if config.residual_distance <= 0 or config.surface_spacing <= 0:
        raise ValueError(f"export_scene: residual_distance ({config.residual_distance}) and surface_spacing "
                         f"({config.surface_spacing}) must be positive metres")
    placed = gather_instances("export_scene", registrations, model)
    check_transforms("export_scene", placed.registrations.transforms)
    if isinstance(config.model_path, (list, tuple)):
        paths = [str(p) if p is not None else "" for p in config.model_path]
    else:
        paths = [str(config.model_path or "")] * len(placed.models)
    if len(paths) != len(placed.models):
        raise ValueError(f"export_scene: model_path lists {len(paths)} paths for {len(placed.models)} models; "
                         "give one path per model, in the order of the model inputs")
    rng = np.random.default_rng(config.seed)

    linked = linked_instances("export_scene", placed, articulations, kinematics)
    residual_cloud = scene.subset(placed_residual_mask(scene, placed, config.residual_distance,
                                                       config.surface_spacing, config.max_surface_samples, rng,
                                                       linked))

    files = {
        "instances.json": instances_json(placed, paths, articulations),
        "instances.csv": instances_csv(placed),
        "scene.glb": scene_glb(placed, residual_cloud, config.max_glb_points, rng, linked),
        "residual.ply": ply_bytes(residual_cloud, comment=(
            f"mrg-pipeline residual scan: points farther than {config.residual_distance} m "
            f"from all {len(placed)} registered instances")),
    }
    return {"files": FileBundle(files)}


# --- instances.json / instances.csv ---------------------------------------------------------

def _finite_or_none(value: float) -> float | None:
    value = float(value)
    return value if math.isfinite(value) else None


def instances_json(placed: PlacedInstances, model_paths: list[str],
                   articulations: Articulations | None = None) -> bytes:
    """The instances.json contract (see the module docstring) as UTF-8 bytes; one path per model.

    With ``articulations`` (one row per instance, the articulate stage's), an instance of a model
    with joints also gets ``joints`` (name -> rad or m), ``articulated`` (fitted or kept rigid),
    ``articulation`` (why), ``articulation_confidence`` and ``links`` (name -> scan points and
    RMS residual in metres)."""
    registrations = placed.registrations
    if articulations is not None and len(articulations) != len(placed.names):
        raise ValueError(f"export_scene: articulations has {len(articulations)} rows for {len(placed.names)} "
                         "instances; wire the articulate node that read these registrations")
    instances = []
    for index, name in enumerate(placed.names):
        # Key order is part of the contract: T and score first, extras after.
        instances.append({
            "T": [[float(v) for v in row] for row in registrations.transforms[index]],
            "score": _finite_or_none(registrations.scores[index]),
            "name": name,
            "model": placed.model_of(index).name or "model",
            "overlap": _finite_or_none(registrations.overlap[index]),
            "rmse": _finite_or_none(registrations.rmse[index]),
            "inlier_count": int(registrations.inlier_counts[index]),
        })
        if articulations is not None and articulations.joint_names and (
                articulations.fitted[index] or not articulations.status[index].startswith("rigid: another model")):
            instances[-1].update({
                "joints": {n: float(v) for n, v in zip(articulations.joint_names, articulations.joints[index])},
                "articulated": bool(articulations.fitted[index]),
                "articulation": articulations.status[index],
                "articulation_confidence": _finite_or_none(articulations.confidence[index]),
                "links": {link: {"points": int(articulations.link_points[index, k]),
                                 "rms": _finite_or_none(articulations.link_rms[index, k])}
                          for k, link in enumerate(articulations.link_names)},
            })
    models = [{"name": m.name or "model", "path": path} for m, path in zip(placed.models, model_paths)]
    document = {"units": "m", "model": model_paths[0] if model_paths else "", "models": models,
                "instances": instances}
    # allow_nan=False: NaN/Infinity are not JSON; they were mapped to null above.
    return (json.dumps(document, indent=2, allow_nan=False) + "\n").encode("utf-8")


CSV_COLUMNS = ("name", "model", "x_m", "y_m", "z_m", "roll_deg", "pitch_deg", "yaw_deg", "qx", "qy", "qz", "qw", "score")


def instances_csv(placed: PlacedInstances) -> bytes:
    """One row per instance (columns ``CSV_COLUMNS``), full float precision (repr)."""
    registrations = placed.registrations
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(CSV_COLUMNS)
    for index, name in enumerate(placed.names):
        transform = registrations.transforms[index]
        rotation = transform[:3, :3]
        writer.writerow([
            name, placed.model_of(index).name or "model", *(repr(float(v)) for v in transform[:3, 3]),
            *(repr(v) for v in rotation_to_euler_xyz_deg(rotation)),
            *(repr(v) for v in rotation_to_quaternion(rotation)),
            repr(float(registrations.scores[index])),
        ])
    return buffer.getvalue().encode("utf-8")


# --- residual -------------------------------------------------------------------------------

def model_sample_points(model: TriangleMesh, spacing: float, max_samples: int,
                        rng: np.random.Generator) -> np.ndarray:
    """Points densely covering the model, relative to ``model.origin``: (M, 3) float64, metres.

    A mesh gets its vertices plus about area / spacing^2 area-weighted random surface samples
    (random rather than a grid so no face orientation is favoured); a model without faces is
    its points as they are.
    """
    vertices = model.vertices.astype(np.float64)
    if len(model.faces) == 0:
        return vertices
    triangles = vertices[model.faces]  # (F, 3, 3)
    edge_a = triangles[:, 1] - triangles[:, 0]
    edge_b = triangles[:, 2] - triangles[:, 0]
    areas = 0.5 * np.linalg.norm(np.cross(edge_a, edge_b), axis=1)
    total = float(areas.sum())
    count = int(min(max_samples, math.ceil(total / spacing ** 2))) if total > 0 else 0
    if count == 0:
        return vertices
    face = rng.choice(len(areas), size=count, p=areas / total)
    u, v = rng.random(count), rng.random(count)
    # Fold (u, v) outside the triangle back in: uniform barycentric samples.
    outside = u + v > 1.0
    u[outside], v[outside] = 1.0 - u[outside], 1.0 - v[outside]
    samples = triangles[face, 0] + u[:, None] * edge_a[face] + v[:, None] * edge_b[face]
    return np.concatenate([vertices, samples])


def residual_mask(scene: PointCloud, transforms: np.ndarray, model_local: np.ndarray,
                  model_origin: np.ndarray, distance: float) -> np.ndarray:
    """(N,) bool: scan points farther than ``distance`` (metres) from every placed instance.

    One KD-tree over the model points (model frame, relative to ``model_origin``); for each
    instance the scan points are mapped into the model frame and only those inside the
    model's bounding box grown by ``distance`` are queried, so the cost per instance is one
    (N, 3) product plus a query over the points near it. float64 throughout, with the scan
    and model origins folded into one offset, so georeferenced scans keep their precision.
    """
    from scipy.spatial import cKDTree  # here, not at module level: listing the stages needs no scipy

    residual = np.ones(len(scene), dtype=bool)
    if len(transforms) == 0 or len(scene) == 0 or len(model_local) == 0:
        return residual
    tree = cKDTree(model_local)
    low, high = model_local.min(axis=0) - distance, model_local.max(axis=0) + distance
    points = scene.points.astype(np.float64)
    # Query bound slightly above ``distance`` (the tree excludes the bound itself); the
    # comparison below applies the exact "farther than" rule.
    bound = distance * (1 + 1e-9) + 1e-12
    for transform in transforms:  # loop over instances (few), never over points
        rotation, translation = transform[:3, :3], transform[:3, 3]
        # x_model = R^T (x_world - t) - model_origin with x_world = p + scene_origin;
        # row vectors: p @ R + ((scene_origin - t) @ R - model_origin).
        offset = (scene.origin - translation) @ rotation - model_origin
        local = points @ rotation + offset
        near = np.flatnonzero(np.all((local >= low) & (local <= high), axis=1) & residual)
        if len(near) == 0:
            continue
        gap, _ = tree.query(local[near], k=1, distance_upper_bound=bound)
        residual[near[gap <= distance]] = False
    return residual


def placed_residual_mask(scene: PointCloud, placed: PlacedInstances, distance: float, spacing: float,
                         max_samples: int, rng: np.random.Generator,
                         linked: LinkedInstances | None = None) -> np.ndarray:
    """(N,) bool: scan points farther than ``distance`` from every placed instance of every model;
    ``linked``'s instances as their links at the fitted frames."""
    residual = np.ones(len(scene), dtype=bool)
    for index, model in enumerate(placed.models):
        if linked is not None and index == linked.model:
            for k, row in enumerate(linked.rows):  # a loop over instances; each posed model is its own
                transform = placed.registrations.transforms[row]
                posed = _posed_links(linked, k, transform, spacing, max_samples, rng)
                residual &= residual_mask(scene, transform[None], posed, np.zeros(3), distance)
            continue
        transforms = placed.registrations.transforms[placed.model_index == index]
        if len(transforms):
            model_local = model_sample_points(model, spacing, max_samples, rng)
            residual &= residual_mask(scene, transforms, model_local, model.origin, distance)
    return residual


def _posed_links(linked: LinkedInstances, k: int, transform: np.ndarray, spacing: float, max_samples: int,
                 rng: np.random.Generator) -> np.ndarray:
    """(M, 3) float64 samples of row ``k``'s links at their fitted frames, in the instance's frame."""
    local = np.linalg.inv(transform) @ linked.link_transforms[k]
    parts = []
    for frame, (vertices, faces) in zip(local, linked.link_meshes):
        if len(vertices):
            link = model_sample_points(TriangleMesh(vertices, faces), spacing, max_samples, rng)
            parts.append(link @ frame[:3, :3].T + frame[:3, 3])
    return np.concatenate(parts) if parts else np.zeros((0, 3))


# --- residual.ply ---------------------------------------------------------------------------

def ply_bytes(cloud: PointCloud, comment: str = "") -> bytes:
    """Binary little-endian PLY of ``cloud`` in world coordinates.

    x, y, z are double when the cloud has a non-zero origin (float32 would lose millimetres
    at georeferenced coordinates), else float (the stored float32 points, lossless).
    nx, ny, nz (float) and red, green, blue (uchar) are written when the cloud has them.
    """
    georeferenced = bool(np.any(cloud.origin != 0))
    xyz_type, ply_xyz = ("<f8", "double") if georeferenced else ("<f4", "float")
    columns: list[tuple[str, str, str, np.ndarray]] = []
    xyz = cloud.world_points() if georeferenced else cloud.points
    columns += [(axis, xyz_type, ply_xyz, xyz[:, i]) for i, axis in enumerate("xyz")]
    if cloud.normals is not None:
        columns += [(f"n{axis}", "<f4", "float", cloud.normals[:, i]) for i, axis in enumerate("xyz")]
    if cloud.colors is not None:
        columns += [(channel, "u1", "uchar", cloud.colors[:, i]) for i, channel in enumerate(("red", "green", "blue"))]
    packed = np.empty(len(cloud), dtype=[(name, dtype) for name, dtype, _, _ in columns])
    for name, _, _, column in columns:
        packed[name] = column
    header = ["ply", "format binary_little_endian 1.0"]
    if comment:
        header.append("comment " + comment.replace("\n", " "))
    header.append(f"element vertex {len(cloud)}")
    header += [f"property {ply_type} {name}" for name, _, ply_type, _ in columns]
    header.append("end_header")
    return ("\n".join(header) + "\n").encode("ascii") + packed.tobytes()


# --- scene.glb ------------------------------------------------------------------------------

def scene_glb(placed: PlacedInstances, residual: PointCloud, max_points: int, rng: np.random.Generator,
              linked: LinkedInstances | None = None) -> bytes:
    """glTF binary with one node per instance (matrix = T, geometry shared per model) and ``residual_scan``;
    ``linked``'s instances get a node per link instead of the model's mesh (module docstring)."""
    import trimesh  # here, not at module level: a second of imports that listing the stages does not need

    scene = trimesh.Scene()
    if linked is not None:
        _add_linked(scene, placed, linked)
    for index, model in enumerate(placed.models):
        rows = np.flatnonzero(placed.model_index == index)
        if linked is not None and index == linked.model:
            continue
        if len(rows) == 0:
            continue
        geometry_name = model.name or "model"
        names = [placed.names[row] for row in rows]
        transforms = placed.registrations.transforms[rows]
        # glTF positions are float32 anyway; CAD models sit near their origin, so folding the
        # origin in keeps node matrix == T (the pose of model coordinates vertices + origin).
        model_points = model.vertices.astype(np.float64) + model.origin
        if len(model.faces):
            geometry = trimesh.Trimesh(model_points, model.faces, process=False)
        else:
            geometry = trimesh.PointCloud(model_points)
        scene.add_geometry(geometry, geom_name=geometry_name, node_name=names[0], transform=transforms[0])
        for name, transform in zip(names[1:], transforms[1:]):
            # Another node on the same geometry: the GLB stores the mesh once.
            scene.graph.update(frame_to=name, frame_from=scene.graph.base_frame, matrix=transform,
                               geometry=geometry_name)

    # The residual points stay relative to the scan origin (float32-safe) and the node
    # carries the origin as a translation, which glTF stores as a double in its JSON.
    origin_transform = make_transform(np.eye(3), residual.origin)
    if len(residual):
        keep = np.arange(len(residual))
        if len(residual) > max_points:
            keep = np.sort(rng.choice(len(residual), size=max(max_points, 0), replace=False))
        shown = residual.points[keep]
        colors = residual.colors[keep] if residual.colors is not None else None
        if len(shown):
            scene.add_geometry(trimesh.PointCloud(shown, colors=colors), geom_name=RESIDUAL_NODE,
                               node_name=RESIDUAL_NODE, transform=origin_transform)
    if RESIDUAL_NODE not in scene.graph.nodes:
        # Nothing left unexplained (or subsampled away): keep the node, empty, so consumers
        # can rely on it.
        scene.graph.update(frame_to=RESIDUAL_NODE, frame_from=scene.graph.base_frame, matrix=origin_transform)
    if not scene.geometry:
        # trimesh refuses to export a scene without geometry; write the minimal valid GLB.
        return _empty_glb(RESIDUAL_NODE, origin_transform)
    return scene.export(file_type="glb")


def _add_linked(scene: "trimesh.Scene", placed: PlacedInstances, linked: LinkedInstances) -> None:
    """The linked instances' nodes: the instance at T, below it its link tree (module docstring)."""
    import trimesh

    if len(linked.rows) == 0:
        return
    kinematics = linked.kinematics
    model_name = placed.models[linked.model].name or "model"
    links = kinematics.link_names
    parent = linked.link_parent()
    # tree order: a link's parent node exists before it
    order = [*np.flatnonzero(parent < 0).tolist(), *kinematics.joint_child.tolist()]
    geometry = {}
    base = scene.graph.base_frame
    for k, row in enumerate(linked.rows):
        name = placed.names[row]
        transform = placed.registrations.transforms[row]
        scene.graph.update(frame_to=name, frame_from=base, matrix=transform)
        local = linked.local_transforms(k, transform)
        for link in order:
            node, above = f"{name}/{links[link]}", name if parent[link] < 0 else f"{name}/{links[parent[link]]}"
            vertices, faces = linked.link_meshes[link]
            if not len(faces):
                scene.graph.update(frame_to=node, frame_from=above, matrix=local[link])
            elif link not in geometry:  # the first instance adds the link's mesh, the others share it
                geometry[link] = f"{model_name}/{links[link]}"
                scene.add_geometry(trimesh.Trimesh(vertices, faces, process=False), geom_name=geometry[link],
                                   node_name=node, parent_node_name=above, transform=local[link])
            else:
                scene.graph.update(frame_to=node, frame_from=above, matrix=local[link], geometry=geometry[link])


def _empty_glb(node_name: str, matrix: np.ndarray) -> bytes:
    """A valid glTF 2.0 binary holding a single node without geometry."""
    node: dict = {"name": node_name}
    if not np.allclose(matrix, np.eye(4)):
        node["matrix"] = [float(v) for v in np.asarray(matrix).flatten(order="F")]  # glTF is column-major
    document = {
        "asset": {"version": "2.0", "generator": "mrg-pipeline export_scene"},
        "scene": 0, "scenes": [{"nodes": [0]}], "nodes": [node],
    }
    chunk = json.dumps(document, separators=(",", ":")).encode("utf-8")
    chunk += b" " * (-len(chunk) % 4)  # the JSON chunk is padded with spaces to 4 bytes
    header = struct.pack("<4sII", b"glTF", 2, 12 + 8 + len(chunk))
    return header + struct.pack("<I4s", len(chunk), b"JSON") + chunk
