"""Stage ``export_sim``: the registered scene for a simulator and a 3D viewer.

Files of the bundle (scan world frame, metres):

``scene.xml``   MuJoCo MJCF world: a fixed body per instance at its pose, the model mesh
                asset, the residual scan as a height field (see ``plugins.export.mjcf``).
``model.stl``   the mesh scene.xml references (relative path, same directory): the model in
                its own frame (origin folded in), decimated to ``max_mesh_faces``, a point
                model as its convex hull.
``scene.mcap``  one Foxglove file: scan, a frame per instance, the models at their poses with
                ID labels (see ``plugins.export.foxglove_scene``).

A separate stage from ``export_scene`` so that each is cached on its own (re-tuning the
height field does not rewrite scene.glb) and so that export_scene's file set, which
downstream tools rely on, is unchanged. Both name and colour instances alike
(``plugins.export.common``). One model per run: several models are out of scope for now.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from mrg_pipeline.artefacts import FileBundle, PointCloud, Registrations, TriangleMesh
from mrg_pipeline.registry import stage

from .common import check_transforms, export_mesh, instance_colors, instance_names, stl_bytes
from .foxglove_scene import scene_mcap
from .mjcf import MODEL_FILE, residual_heightfield, scene_mjcf
from .scene import model_sample_points, residual_mask


@dataclass
class ExportSimConfig:
    # Residual = scan points farther than this from every placed instance (metres); the same
    # rule and default as export_scene's residual.ply, so the height field shows what it does.
    residual_distance: float = 0.03
    # Model surface sample spacing (metres) and cap for that distance test (as export_scene).
    surface_spacing: float = 0.005
    max_surface_samples: int = 2_000_000
    # model.stl / scene.xml mesh: MuJoCo's STL reader refuses more than 200 000 faces.
    max_mesh_faces: int = 200_000
    # scene.mcap triangle lists are JSON (about 60 bytes per vertex per instance): 50 000
    # faces keep a robot recognisable at a few MB per instance.
    max_view_faces: int = 50_000
    # scene.mcap scan: random subsample cap; Foxglove stays fluid around a million points.
    max_scan_points: int = 1_000_000
    # Height field grid spacing (metres): 5 cm resolves fences and table edges; it grows when
    # the grid would exceed hfield_max_cells vertices (250 000: about 2 MB of scene.xml).
    hfield_cell: float = 0.05
    hfield_max_cells: int = 250_000
    # Residual points more than this above the floor (metres) are left out of the height
    # field: a hall ceiling or crane would otherwise fill the cell up to its height.
    hfield_max_height: float = 3.0
    # A grid vertex with fewer residual points than this stays at floor level, and one with
    # more takes this quantile of their heights: stray scan points must not stand as spikes.
    hfield_min_points: int = 3
    hfield_quantile: float = 0.95
    # World z of the floor (metres); None: the 1st percentile of the residual points' z.
    floor_z: Optional[float] = None
    # An infinite floor plane at the floor level, so that things dropped in the cell land.
    floor_plane: bool = True
    # Seed of the surface sampling and of the scan subsample (exports are reproducible).
    seed: int = 0


@stage(
    "export_sim",
    version="1",
    inputs={"registrations": Registrations, "scene": PointCloud, "model": TriangleMesh},
    outputs={"files": FileBundle},
    config=ExportSimConfig,
)
def export_sim(config: ExportSimConfig, registrations: Registrations, scene: PointCloud,
               model: TriangleMesh) -> dict:
    """Write scene.xml (MJCF), model.stl and scene.mcap (Foxglove) for the registered instances.

    registrations: J world-frame model-to-scene poses; scene: the input scan (N points);
    model: the CAD model the poses refer to. Returns ``{"files": FileBundle}``.
    """
    for name in ("residual_distance", "surface_spacing"):
        if not getattr(config, name) > 0:
            raise ValueError(f"export_sim: {name} ({getattr(config, name)}) must be positive metres")
    if config.max_scan_points < 0:
        raise ValueError(f"export_sim: max_scan_points ({config.max_scan_points}) must be >= 0")
    transforms = registrations.transforms
    check_transforms("export_sim", transforms)
    names = instance_names(model, len(registrations))
    colors = instance_colors(len(registrations))
    rng = np.random.default_rng(config.seed)

    model_local = model_sample_points(model, config.surface_spacing, config.max_surface_samples, rng)
    residual = scene.subset(residual_mask(scene, transforms, model_local, model.origin, config.residual_distance))
    heightfield = residual_heightfield(residual.world_points(), config.hfield_cell, config.hfield_max_cells,
                                       config.hfield_max_height, config.floor_z, config.hfield_min_points,
                                       config.hfield_quantile)
    floor_z = None
    if config.floor_plane:
        if heightfield is not None:
            floor_z = heightfield.floor_z
        elif config.floor_z is not None:
            floor_z = float(config.floor_z)
        else:  # nothing left of the scan: the instances stand on the floor
            floor_z = float(transforms[:, 2, 3].min()) if len(transforms) else 0.0

    mesh_vertices, mesh_faces = export_mesh(model, config.max_mesh_faces)
    view_vertices, view_faces = export_mesh(model, config.max_view_faces)
    mesh_name = model.name or "model"

    shown = scene
    if len(scene) > config.max_scan_points:
        shown = scene.subset(np.sort(rng.choice(len(scene), size=config.max_scan_points, replace=False)))
    # The viewer needs positions and colours only; normals and labels would double the file.
    shown = PointCloud(shown.points, colors=shown.colors, origin=shown.origin)

    files = {
        "scene.xml": scene_mjcf(names, transforms, colors, mesh_name, heightfield, floor_z),
        MODEL_FILE: stl_bytes(mesh_vertices, mesh_faces, header=f"mrg-pipeline model {mesh_name}"),
        "scene.mcap": scene_mcap(shown, names, colors, registrations, view_vertices, view_faces, mesh_name),
    }
    return {"files": FileBundle(files)}
