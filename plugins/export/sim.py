"""Stage ``export_sim``: the registered scene for a simulator and a 3D viewer.

Files of the bundle (scan world frame, metres):

``scene.xml``   MuJoCo MJCF world: a fixed body per instance at its pose, a mesh asset per
                model, the residual scan as a height field (see ``plugins.export.mjcf``); an
                instance of a URDF model with the articulate stage's fit is its kinematic tree
                with joints at the fitted q.
``model.stl``   the mesh scene.xml references (relative path, same directory): the model in
                its own frame (origin folded in), decimated to ``max_mesh_faces``, a point
                model as its convex hull. With several models: ``model_<name>.stl`` each.
``link_<model>_<link>.stl``  a URDF model's link meshes in their link frames (scene.xml's link
                geoms), when its instances are exported link by link.
``scene.mcap``  one Foxglove file: scan, a frame per instance, the models at their poses with
                ID labels, and the correspondences as line lists when the stage is given
                them (see ``plugins.export.foxglove_scene``).

A separate stage from ``export_scene`` so that each is cached on its own (re-tuning the
height field does not rewrite scene.glb) and so that export_scene's file set, which
downstream tools rely on, is unchanged. Both name and colour instances alike
(``plugins.export.common``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Optional

import numpy as np

from mrg_pipeline.artefacts import (Articulations, Correspondences, FileBundle, KinematicModel, PointCloud,
                                   Registrations, TriangleMesh)
from mrg_pipeline.registry import stage

from .common import (PlacedInstances, as_list, check_transforms, decimated_link_meshes, export_mesh, gather_instances,
                     instance_colors, linked_instances, stl_bytes)
from .mjcf import link_file, model_file, residual_heightfield, scene_mjcf
from .scene import placed_residual_mask

if TYPE_CHECKING:
    from .foxglove_scene import CorrespondenceView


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
    # scene.mcap triangle lists are protobuf (about 50 bytes per vertex per instance): 50 000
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
    # Correspondences drawn in scene.mcap (a debugging view): one label per wired set, e.g.
    # [putative] for FPFH, [coarse, dense] for MRG; a missing label is the set's index.
    correspondence_labels: list[str] = field(default_factory=lambda: ["putative"])
    # Lines drawn per set and model (random subsample): protobuf costs ~130 bytes a line.
    max_correspondence_lines: int = 5000
    # A match agrees with an instance when the instance maps its model point within this of
    # its scan point (metres): two coarse voxels, the estimators' inlier rule.
    inlier_distance: float = 0.06
    # The matched model cloud is drawn this far (metres) beyond the scan's +x edge.
    model_gap: float = 1.0
    # Seed of the surface sampling and of the scan subsample (exports are reproducible).
    seed: int = 0


@stage(
    "export_sim",
    version="1",
    inputs={"registrations": Registrations, "scene": PointCloud, "model": TriangleMesh,
            "correspondences": Correspondences, "correspondence_model": PointCloud,
            "correspondence_scene": PointCloud, "articulations": Articulations, "kinematics": KinematicModel},
    outputs={"files": FileBundle},
    config=ExportSimConfig,
    fan_in=("registrations", "model", "correspondences", "correspondence_model", "correspondence_scene"),
    optional_inputs=("correspondences", "correspondence_model", "correspondence_scene", "articulations",
                     "kinematics"),
)
def export_sim(config: ExportSimConfig, registrations: list[Registrations], scene: PointCloud,
               model: list[TriangleMesh], correspondences: list[Correspondences] | None = None,
               correspondence_model: list[PointCloud] | None = None,
               correspondence_scene: list[PointCloud] | None = None,
               articulations: Articulations | None = None, kinematics: KinematicModel | None = None) -> dict:
    """Write scene.xml (MJCF), model.stl and scene.mcap (Foxglove) for the registered instances.

    registrations: per model, its world-frame model-to-scene poses; scene: the input scan
    (N points); model: the CAD models, aligned with registrations. Optional, for the
    correspondence view: correspondences, each with the model and scene (scan) clouds it
    indexes; K sets per model, listed model after model (K = len / models). Optional,
    for robots link by link: the articulate stage's articulations with the URDF model's kinematics.
    Returns ``{"files": FileBundle}``.
    """
    # Here, not at module level: the Foxglove SDK is not needed to load the registry.
    from .foxglove_scene import scene_mcap

    for name in ("residual_distance", "surface_spacing"):
        if not getattr(config, name) > 0:
            raise ValueError(f"export_sim: {name} ({getattr(config, name)}) must be positive metres")
    if config.max_scan_points < 0:
        raise ValueError(f"export_sim: max_scan_points ({config.max_scan_points}) must be >= 0")
    placed = gather_instances("export_sim", registrations, model)
    transforms = placed.registrations.transforms
    check_transforms("export_sim", transforms)
    names = placed.names
    colors = instance_colors(len(placed))
    rng = np.random.default_rng(config.seed)

    linked = linked_instances("export_sim", placed, articulations, kinematics)
    residual = scene.subset(placed_residual_mask(scene, placed, config.residual_distance, config.surface_spacing,
                                                 config.max_surface_samples, rng, linked))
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

    mesh_names = [m.name or "model" for m in placed.models]
    stl_files = {model_file(mesh_names, index): stl_bytes(*export_mesh(m, config.max_mesh_faces),
                                                          header=f"mrg-pipeline model {mesh_names[index]}")
                 for index, m in enumerate(placed.models)}
    view_meshes = [export_mesh(m, config.max_view_faces) for m in placed.models]
    view_links = None
    if linked is not None and len(linked.rows):
        links = linked.kinematics.link_names
        robot = mesh_names[linked.model]
        stl_links = decimated_link_meshes(linked.link_meshes, config.max_mesh_faces, links)
        stl_files.update({link_file(robot, link): stl_bytes(*mesh, header=f"mrg-pipeline {robot} link {link}")
                          for link, mesh in zip(links, stl_links) if len(mesh[1])})
        view_links = decimated_link_meshes(linked.link_meshes, config.max_view_faces, links)
    views = correspondence_views(config, placed, scene, correspondences, correspondence_model,
                                 correspondence_scene, rng)

    shown = scene
    if len(scene) > config.max_scan_points:
        shown = scene.subset(np.sort(rng.choice(len(scene), size=config.max_scan_points, replace=False)))
    # The viewer needs positions and colours only; normals and labels would double the file.
    shown = PointCloud(shown.points, colors=shown.colors, origin=shown.origin)

    files = {
        "scene.xml": scene_mjcf(names, transforms, colors, mesh_names, placed.model_index, heightfield, floor_z,
                                stl_files, linked),
        **stl_files,
        "scene.mcap": scene_mcap(shown, names, colors, placed.registrations, view_meshes, placed.model_index,
                                 mesh_names, views, linked, view_links),
    }
    return {"files": FileBundle(files)}


def correspondence_views(config: ExportSimConfig, placed: PlacedInstances, scene: PointCloud,
                         correspondences, model_clouds, scene_clouds,
                         rng: np.random.Generator) -> list[CorrespondenceView]:
    """The matches to draw: each set's model points shifted beside the scan, lines to the scan points."""
    from .foxglove_scene import CorrespondenceView

    if correspondences is None:
        return []
    correspondences, model_clouds, scene_clouds = (as_list(correspondences), as_list(model_clouds or []),
                                                   as_list(scene_clouds or []))
    models = len(placed.models)
    if not (len(correspondences) == len(model_clouds) == len(scene_clouds)) or len(correspondences) % models:
        raise ValueError(
            f"export_sim: {len(correspondences)} correspondences, {len(model_clouds)} correspondence_model and "
            f"{len(scene_clouds)} correspondence_scene inputs for {models} models; wire the same number of each, "
            "a whole number of sets per model, listed model after model")
    per_model = len(correspondences) // models
    labels = list(config.correspondence_labels)
    scan_world = scene.world_points() if len(scene) else np.zeros((1, 3))
    low, high = scan_world.min(axis=0), scan_world.max(axis=0)
    views = []
    for position, (matches, model_cloud, scene_cloud) in enumerate(zip(correspondences, model_clouds, scene_clouds)):
        model_index, set_index = divmod(position, per_model)
        if len(matches) and (matches.model_rows.max() >= len(model_cloud)
                             or matches.scene_rows.max() >= len(scene_cloud)):
            raise ValueError(f"export_sim: correspondence set {position} indexes past its clouds "
                             f"({len(model_cloud)} model, {len(scene_cloud)} scene points); "
                             "wire the clouds it was computed on")
        model_world = model_cloud.world_points()
        # Beside the scan, past its +x edge, at floor level: the lines fan out from one side.
        model_low, model_high = model_world.min(axis=0), model_world.max(axis=0)
        shift = np.array([high[0] + config.model_gap - model_low[0],
                          0.5 * (low[1] + high[1]) - 0.5 * (model_low[1] + model_high[1]), low[2] - model_low[2]])
        keep = np.arange(len(matches))
        if len(keep) > config.max_correspondence_lines:
            keep = np.sort(rng.choice(len(keep), size=config.max_correspondence_lines, replace=False))
        model_points = model_world[matches.model_rows[keep]]
        scan_points = scene_cloud.world_points()[matches.scene_rows[keep]]
        agrees = np.zeros(len(keep), dtype=bool)
        for transform in placed.registrations.transforms[placed.model_index == model_index]:
            mapped = model_points @ transform[:3, :3].T + transform[:3, 3]
            agrees |= np.linalg.norm(mapped - scan_points, axis=1) <= config.inlier_distance
        label = labels[set_index] if set_index < len(labels) else str(set_index)
        views.append(CorrespondenceView(label, placed.models[model_index].name or "model", model_world + shift,
                                        shift, model_points + shift, scan_points, agrees))
    return views
