"""The ``preprocess`` stage: clean, downsample and orient the scene scan and the CAD model alike.

Scene and model go through the same voxel grid, normal estimation and orientation rule, because
FPFH compares local histograms that change with density and normal sign.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mrg_pipeline.artefacts import PointCloud, TriangleMesh
from mrg_pipeline.registry import non_key, stage

from plugins.lib import clouds as ops
from plugins.lib import meshes

ORIENTATIONS = ("centroid", "viewpoint", "none")


@dataclass
class PreprocessConfig:
    # Coarse grid for features and hypotheses. The paper's 0.05 m suits learned features; FPFH
    # needs thin links (a UR10's forearm is ~0.09 m across) at 3+ voxels, or it misses robots,
    # at the price of a slower FPFH.
    voxel_size: float = 0.03
    # Fine grid for ICP and the final overlap; 0 keeps the full resolution of the scan.
    fine_voxel_size: float = 0.01
    outlier_removal: bool = True
    # Statistical outlier removal: mean distance to this many neighbours, judged against
    # mean + outlier_std_ratio * std over the cloud. Applied to the coarse cloud and inherited by
    # the fine one (nearest coarse point), so both clouds drop the same sparse stray returns.
    outlier_neighbors: int = 16
    outlier_std_ratio: float = 3.0
    # PCA normals over a ball of normal_radius_factor voxels (at each cloud's own voxel size).
    normal_radius_factor: float = 2.5
    normal_max_nn: int = 40
    # "centroid": away from the centroid of the orient_neighbors nearest points, on scene and
    # model alike; "viewpoint": the scene faces (viewpoint_x, viewpoint_y, viewpoint_z) (world
    # frame, the scanner position) and the model keeps its mesh's outward face normals
    # (centroid rule when the model has no faces); "none": PCA sign as it comes (not advised).
    orientation: str = "centroid"
    orient_neighbors: int = 64
    viewpoint_x: float = 0.0
    viewpoint_y: float = 0.0
    viewpoint_z: float = 0.0
    # The floor joins every robot base to its surroundings and dominates the scan; removing it
    # keeps floor points out of the features and the hypotheses. World z is up.
    remove_floor: bool = True
    floor_distance: float = 0.03          # metres from the fitted plane that count as floor
    floor_max_tilt_deg: float = 10.0      # how far from horizontal the floor may be
    floor_min_fraction: float = 0.05      # a plane with fewer coarse points is not the floor
    floor_iterations: int = 400
    # Model surface samples per (fine voxel)^2 of area before the voxel grid: > 1 so every
    # occupied model voxel holds several samples, like a scan's voxels do.
    model_samples_per_voxel_area: float = 4.0
    max_model_samples: int = 2_000_000
    seed: int = 0
    workers: int = non_key(2)


def _check(config: PreprocessConfig) -> None:
    if config.voxel_size <= 0:
        raise ValueError(f"preprocess.voxel_size must be > 0 metres, got {config.voxel_size}")
    if config.fine_voxel_size < 0:
        raise ValueError(f"preprocess.fine_voxel_size must be >= 0 (0 = full resolution), got {config.fine_voxel_size}")
    if config.orientation not in ORIENTATIONS:
        raise ValueError(f"preprocess.orientation must be one of {ORIENTATIONS}, got {config.orientation!r}")


def _normals(points: np.ndarray, voxel: float, config: PreprocessConfig) -> np.ndarray:
    return ops.estimate_normals(points, config.normal_radius_factor * voxel, config.normal_max_nn)


def _orient(points: np.ndarray, normals: np.ndarray, config: PreprocessConfig, viewpoint=None) -> np.ndarray:
    if config.orientation == "none":
        return normals
    if viewpoint is not None:
        return ops.orient_towards_point(points, normals, viewpoint)
    return ops.orient_away_from_local_centroid(points, normals, config.orient_neighbors, config.workers)


def _cloud(points, normals, colors, labels, origin) -> PointCloud:
    return PointCloud(points.astype(np.float32), normals.astype(np.float32), colors, labels, np.array(origin, np.float64))


def _scene(config: PreprocessConfig, scene: PointCloud, rng: np.random.Generator) -> tuple[PointCloud, PointCloud]:
    keep = np.flatnonzero(ops.finite_rows(scene.points))  # input normals are recomputed: only points must be finite
    # Exact duplicates (a scan exported twice over, overlapping tiles merged) would weight their
    # voxels' centroids and, at full resolution, collapse every normal's neighbourhood to one spot;
    # the first occurrence of each point gives the same clouds as a scan without them.
    keep = keep[ops.unique_rows(scene.points[keep])]
    points = scene.points[keep].astype(np.float64)
    if len(points) < 10:
        raise ValueError(
            f"preprocess: the scene has {len(points)} finite points (of {len(scene)}); need at least 10 — "
            "check the scan file or the io stage's cropping"
        )
    colors = None if scene.colors is None else scene.colors[keep]
    labels = None if scene.labels is None else scene.labels[keep]

    coarse, coarse_colors, coarse_labels = ops.voxel_downsample(points, config.voxel_size, colors, labels)
    fine, fine_colors, fine_labels = ops.voxel_downsample(points, config.fine_voxel_size, colors, labels)

    inlier = np.ones(len(coarse), bool)
    if config.outlier_removal:
        inlier = ops.statistical_outliers(coarse, config.outlier_neighbors, config.outlier_std_ratio, config.workers)
    plane = None
    if config.remove_floor:
        normals = _normals(coarse, config.voxel_size, config)
        plane = ops.fit_horizontal_plane(
            coarse[inlier], normals[inlier], config.floor_distance, config.floor_max_tilt_deg,
            config.floor_iterations, rng,
        )
        if plane is not None and plane[2].sum() < config.floor_min_fraction * inlier.sum():
            plane = None

    def off_floor(points: np.ndarray) -> np.ndarray:
        return np.ones(len(points), bool) if plane is None else np.abs(points @ plane[0] + plane[1]) >= config.floor_distance

    coarse_keep = inlier & off_floor(coarse)
    if coarse_keep.sum() < 10:
        if plane is not None and (inlier & ~off_floor(coarse)).sum() >= 0.9 * inlier.sum():
            raise ValueError(
                f"the scan is a bare floor: {int(coarse_keep.sum())} of {len(coarse)} scene points lie off the "
                "floor plane, so no robot stands in it; if the robots are scanned from below or the floor is "
                "the object, set preprocess.remove_floor=false")
        raise ValueError(
            f"preprocess: only {int(coarse_keep.sum())} scene points survive outlier and floor removal; "
            "set preprocess.remove_floor: false, raise outlier_std_ratio, or lower voxel_size"
        )
    # The fine cloud inherits the outlier decision of its nearest coarse point, so both clouds drop
    # the same stray returns; the floor plane is applied to fine points directly (sharper edge).
    # Floor points first: they are most of a cell's scan and need no nearest coarse point.
    fine_keep = off_floor(fine)
    _, nearest = ops.scan_tree(coarse).query(fine[fine_keep], k=1, workers=config.workers)
    fine_keep[fine_keep] = inlier[nearest]

    coarse, coarse_colors, coarse_labels = (
        coarse[coarse_keep], None if coarse_colors is None else coarse_colors[coarse_keep],
        None if coarse_labels is None else coarse_labels[coarse_keep],
    )
    fine, fine_colors, fine_labels = (
        fine[fine_keep], None if fine_colors is None else fine_colors[fine_keep],
        None if fine_labels is None else fine_labels[fine_keep],
    )
    viewpoint = None
    if config.orientation == "viewpoint":
        viewpoint = np.array([config.viewpoint_x, config.viewpoint_y, config.viewpoint_z]) - scene.origin
    # Normals again without the floor: floor points would tilt the PCA and shift the centroid near robot bases.
    coarse_normals = _orient(coarse, _normals(coarse, config.voxel_size, config), config, viewpoint)
    fine_voxel = config.fine_voxel_size if config.fine_voxel_size > 0 else max(ops.point_resolution(fine), 1e-6)
    fine_normals = _normals(fine, fine_voxel, config)
    if config.orientation != "none":
        fine_normals = ops.orient_like_reference(fine_normals, fine, coarse, coarse_normals, config.workers)
    return (
        _cloud(coarse, coarse_normals, coarse_colors, coarse_labels, scene.origin),
        _cloud(fine, fine_normals, fine_colors, fine_labels, scene.origin),
    )


def _model(config: PreprocessConfig, model: TriangleMesh, rng: np.random.Generator) -> tuple[PointCloud, PointCloud]:
    vertices = model.vertices.astype(np.float64)
    has_faces = len(model.faces) > 0
    faces = meshes.surface_faces(vertices, model.faces)  # degenerate faces neither get samples nor orient normals
    if has_faces:
        if len(faces) == 0:
            raise ValueError(
                f"preprocess: all {len(model.faces)} faces of the model mesh are degenerate (zero area), so it has no "
                "surface to sample; repair the model mesh or give the model as a point cloud")
        fine_spacing = config.fine_voxel_size if config.fine_voxel_size > 0 else config.voxel_size / 4
        area = meshes.mesh_area(vertices, faces)
        count = int(np.clip(area / fine_spacing**2 * config.model_samples_per_voxel_area, 1000, config.max_model_samples))
        samples = meshes.sample_mesh_surface(vertices, faces, count, rng)
    else:
        samples = vertices[ops.finite_rows(vertices)]
        samples = samples[ops.unique_rows(samples)]  # duplicated model points, as for the scene
    if len(samples) < 10:
        raise ValueError(
            f"preprocess: the model has {len(samples)} usable points; give a mesh with faces or a denser model cloud"
        )
    coarse, _, _ = ops.voxel_downsample(samples, config.voxel_size)
    fine, _, _ = ops.voxel_downsample(samples, config.fine_voxel_size)
    if not has_faces and config.outlier_removal:
        # A scanned model has stray returns like the scene; a sampled CAD surface has none.
        coarse = coarse[ops.statistical_outliers(coarse, config.outlier_neighbors, config.outlier_std_ratio, config.workers)]
    coarse_normals = _normals(coarse, config.voxel_size, config)
    if config.orientation == "viewpoint" and has_faces:
        coarse_normals = _outward(coarse, coarse_normals, vertices, faces)
    else:
        coarse_normals = _orient(coarse, coarse_normals, config)
    fine_voxel = config.fine_voxel_size if config.fine_voxel_size > 0 else max(ops.point_resolution(fine), 1e-6)
    fine_normals = _normals(fine, fine_voxel, config)
    if config.orientation != "none":
        fine_normals = ops.orient_like_reference(fine_normals, fine, coarse, coarse_normals, config.workers)
    return _cloud(coarse, coarse_normals, None, None, model.origin), _cloud(fine, fine_normals, None, None, model.origin)


def _outward(points: np.ndarray, normals: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Flip PCA normals to agree with the nearest mesh face's normal (the CAD's outward side)."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(vertices.astype(np.float32)), o3d.core.Tensor(faces.astype(np.uint32)))
    closest = scene.compute_closest_points(o3d.core.Tensor(points.astype(np.float32)))
    face_normals = closest["primitive_normals"].numpy().astype(np.float64)
    flip = np.einsum("ij,ij->i", normals, face_normals) < 0
    return np.where(flip[:, None], -normals, normals)


@stage(
    "preprocess",
    version="1",
    inputs={"scene": PointCloud, "model": TriangleMesh},
    outputs={"scene_coarse": PointCloud, "scene_fine": PointCloud, "model_coarse": PointCloud, "model_fine": PointCloud},
    config=PreprocessConfig,
)
def preprocess(config: PreprocessConfig, scene: PointCloud, model: TriangleMesh) -> dict:
    """Drop non-finite points, voxel-downsample (coarse and fine), remove outliers and the floor,
    and give both clouds unit normals oriented by the same rule.

    scene: the raw scan (labels, if any, follow the points by per-voxel majority).
    model: the CAD mesh, sampled uniformly over its faces (area-weighted); with (0, 3) faces its
        vertices are the model cloud.
    Returns PointClouds (float32 points relative to the input's origin, float32 unit normals).
    """
    _check(config)
    rng = np.random.default_rng(config.seed)
    scene_coarse, scene_fine = _scene(config, scene, rng)
    model_coarse, model_fine = _model(config, model, rng)
    return {"scene_coarse": scene_coarse, "scene_fine": scene_fine, "model_coarse": model_coarse, "model_fine": model_fine}
