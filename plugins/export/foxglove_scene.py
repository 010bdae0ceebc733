"""``scene.mcap``: the registered scene as one MCAP file that opens in Foxglove.

Written with the official Foxglove SDK (``foxglove-sdk``): its typed messages, encoded as
protobuf with the schemas the SDK ships (each file carries them, as Foxglove expects), and
its MCAP writer (zstd chunks, CRCs, a summary with indexes). All messages are at log time 0
since the scene is static. Topics:

``/scan``    ``foxglove.PointCloud`` in frame ``scene``: the input scan (randomly subsampled
             to at most ``max_points``), packed ``x``/``y``/``z`` float32 relative to the scan
             origin (the message pose carries the origin, so georeferenced scans keep their
             precision); ``red``/``green``/``blue`` uint8 fields when the scan has colours:
             the same packing as the cache's PointCloud codec (mrg_pipeline.codecs).
``/tf``      one ``foxglove.FrameTransform`` per instance: parent ``scene``, child
             ``<model>_NN``, translation and rotation = the instance's T. An instance of a URDF
             model exported link by link (the articulate stage's fit) adds one per link: child
             ``<model>_NN/<link>``, parent its parent link's frame (the root link's: the
             instance's), the link's frame in its parent's at the fitted configuration.
``/models``  one ``foxglove.SceneUpdate`` with one entity per instance, in the instance's
             own frame (``frame_locked``): its model as a ``TriangleListPrimitive`` (indexed
             vertices, in the instance colour of the pictures), a billboard
             ``TextPrimitive`` with the instance name above it, and the registration's
             model, score, overlap, rmse and inlier count as entity metadata. A linked
             instance's entity has the label only; each of its links is an entity
             ``<model>_NN/<link>`` in that link's frame with the link's mesh.
``/correspondences/<label>``  (a debugging view, when the export is given correspondences)
             one ``foxglove.SceneUpdate`` per correspondence set and model: the model's points
             (``/correspondences/<label>/<model>``, a ``foxglove.PointCloud``) shown beside the
             scan, shifted along x by ``model_offset``, and a ``LINE_LIST`` from each model
             point to its matched scan point, green when the match agrees with a registered
             instance of that model (within ``inlier_distance``), grey otherwise. Putative
             FPFH matches, MRG's coarse superpoint matches and its dense matches each get a
             label (``correspondence_labels``).

Why triangle lists and not a ``ModelPrimitive`` with an embedded GLB: glTF is Y-up and
viewers differ in whether they rotate it to Z-up; a triangle list has no such ambiguity.
Its protobuf costs about 50 bytes per vertex per instance (indices included), so the mesh is decimated to
``max_faces`` for this file (the simulator's model.stl keeps more detail).

Why the cache (mrg_pipeline.codecs) does not use the SDK too: a cache entry must decode back
into the exact artefact (float64 arrays, labels, extra fields), the SDK only writes, and its
well-known types hold none of the pipeline's own artefacts; the cache's JSON messages also
open in Foxglove as they are.

File metadata ``mrg_scene``: units, model names, instance count, frame.
"""

from __future__ import annotations

import io
from dataclasses import dataclass

import foxglove
import numpy as np
from foxglove.channels import FrameTransformChannel, PointCloudChannel, SceneUpdateChannel
from foxglove.mcap import MCAPCompression, MCAPWriteOptions
from foxglove.messages import (
    Color,
    Duration,
    FrameTransform,
    KeyValuePair,
    LinePrimitive,
    LinePrimitiveLineType,
    PackedElementField,
    PackedElementFieldNumericType,
    Point3,
    Pose,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    TextPrimitive,
    Timestamp,
    TriangleListPrimitive,
    Vector3,
)
from foxglove.messages import PointCloud as FoxglovePointCloud

from mrg_pipeline.artefacts import PointCloud, Registrations
from mrg_pipeline.geometry import rotation_to_quaternion

FRAME = "scene"
SCAN_TOPIC, TF_TOPIC, MODELS_TOPIC = "/scan", "/tf", "/models"
CORRESPONDENCES_TOPIC = "/correspondences"
METADATA_NAME = "mrg_scene"

_NUMERIC_TYPES = {np.dtype(np.uint8): PackedElementFieldNumericType.Uint8,
                  np.dtype(np.float32): PackedElementFieldNumericType.Float32}


def _zero_time() -> Timestamp:
    return Timestamp(sec=0, nsec=0)


def _identity_pose() -> Pose:
    return Pose(position=Vector3(x=0.0, y=0.0, z=0.0), orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0))


def _points(values: np.ndarray) -> list[Point3]:
    """(N, 3) float64 as Point3 messages (the SDK's triangle and line primitives take no arrays)."""
    return [Point3(x=x, y=y, z=z) for x, y, z in np.asarray(values, np.float64).tolist()]


def _color(rgb, alpha: float = 1.0) -> Color:
    return Color(r=float(rgb[0]), g=float(rgb[1]), b=float(rgb[2]), a=float(alpha))


def point_cloud(cloud: PointCloud) -> FoxglovePointCloud:
    """foxglove.PointCloud of a cloud: packed x/y/z float32 (+ red/green/blue uint8), origin as pose."""
    columns = [(axis, cloud.points[:, i].astype(np.float32)) for i, axis in enumerate("xyz")]
    if cloud.colors is not None:
        columns += [(channel, cloud.colors[:, i]) for i, channel in enumerate(("red", "green", "blue"))]
    dtype = np.dtype({"names": [name for name, _ in columns], "formats": [column.dtype for _, column in columns]})
    packed = np.empty(len(cloud.points), dtype=dtype)
    for name, column in columns:
        packed[name] = column
    fields = [PackedElementField(name=name, offset=int(dtype.fields[name][1]),
                                 type=_NUMERIC_TYPES[dtype.fields[name][0]]) for name, _ in columns]
    x, y, z = (float(v) for v in cloud.origin)
    return FoxglovePointCloud(timestamp=_zero_time(), frame_id=FRAME,
                              pose=Pose(position=Vector3(x=x, y=y, z=z),
                                        orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)),
                              point_stride=int(dtype.itemsize), fields=fields, data=packed.tobytes())


def frame_transform(name: str, transform: np.ndarray, parent: str = FRAME) -> FrameTransform:
    """foxglove.FrameTransform ``parent`` -> ``name`` for a (4, 4) pose in the parent's frame."""
    qx, qy, qz, qw = rotation_to_quaternion(transform[:3, :3])
    tx, ty, tz = (float(v) for v in transform[:3, 3])
    return FrameTransform(timestamp=_zero_time(), parent_frame_id=parent, child_frame_id=name,
                          translation=Vector3(x=tx, y=ty, z=tz),
                          rotation=Quaternion(x=float(qx), y=float(qy), z=float(qz), w=float(qw)))


def _metadata(registrations: Registrations, index: int) -> list[KeyValuePair]:
    values = {"score": registrations.scores[index], "overlap": registrations.overlap[index],
              "rmse_m": registrations.rmse[index], "inlier_count": registrations.inlier_counts[index]}
    return [KeyValuePair(key=key, value=repr(value.item())) for key, value in values.items()]


def _entity(entity_id: str, frame_id: str, frame_locked: bool = True, **primitives) -> SceneEntity:
    # lifetime zero: shown until replaced; frame_locked: follows its frame if a user edits the transform.
    return SceneEntity(timestamp=_zero_time(), frame_id=frame_id, id=entity_id, lifetime=Duration(sec=0, nsec=0),
                       frame_locked=frame_locked, **primitives)


def scene_entities(names: list[str], colors: np.ndarray, registrations: Registrations,
                   meshes: list[tuple[np.ndarray, np.ndarray]], mesh_index: np.ndarray,
                   model_names: list[str] | None = None, linked=None,
                   link_meshes: list[tuple[np.ndarray, np.ndarray]] | None = None) -> SceneUpdate:
    """foxglove.SceneUpdate: one entity per instance (module docstring).

    meshes: per model, vertices (V, 3) float64 model coordinates, metres, and faces (F, 3)
    int64; mesh_index: (J,) int64 model of each instance; linked: the instances drawn link by
    link (``plugins.export.common.LinkedInstances``) with their link_meshes (link frames). Vertices
    are rounded to the micrometre, far below scan precision, as the JSON version of this file did.
    """
    row_of = linked.row_of() if linked is not None else {}
    drawn_links = [(_points(np.round(v, 6)), f.reshape(-1).tolist()) for v, f in (link_meshes or [])]
    drawn = []
    for vertices, faces in meshes:
        # The label floats 10 % of the model's height above its top, over its footprint centre.
        low, high = (vertices.min(axis=0), vertices.max(axis=0)) if len(vertices) else (np.zeros(3), np.zeros(3))
        label_at = [(low[0] + high[0]) / 2, (low[1] + high[1]) / 2, high[2] + 0.1 * (high[2] - low[2])]
        drawn.append((_points(np.round(vertices, 6)), faces.reshape(-1).tolist(), [float(v) for v in label_at]))
    entities = []
    for index, (name, color, mesh) in enumerate(zip(names, colors, np.asarray(mesh_index, np.int64))):
        points, indices, (lx, ly, lz) = drawn[mesh]
        metadata = _metadata(registrations, index)
        if model_names is not None:
            metadata.insert(0, KeyValuePair(key="model", value=model_names[mesh]))
        triangles = [TriangleListPrimitive(pose=_identity_pose(), points=points, color=_color(color),
                                           indices=indices)]
        if index in row_of:
            triangles = []
            for link, (link_points, link_indices) in zip(linked.kinematics.link_names, drawn_links):
                if link_indices:
                    entities.append(_entity(f"{name}/{link}", f"{name}/{link}", triangles=[TriangleListPrimitive(
                        pose=_identity_pose(), points=link_points, color=_color(color), indices=link_indices)]))
        entities.append(_entity(
            name, name, metadata=metadata,
            triangles=triangles,
            texts=[TextPrimitive(pose=Pose(position=Vector3(x=lx, y=ly, z=lz),
                                           orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)),
                                 billboard=True, font_size=18.0, scale_invariant=True,  # pixels
                                 color=_color(color), text=name)],
        ))
    return SceneUpdate(entities=entities)


@dataclass
class CorrespondenceView:
    """One set of model-to-scene matches to draw (world frame, metres).

    label:        topic suffix (``putative``, ``coarse``, ``dense``) and entity id.
    model_name:   the model whose points are matched.
    model_points: (M, 3) float64 world points of the model cloud as drawn (already shifted
                  beside the scan).
    model_shift:  (3,) float64 the shift applied to them.
    starts:       (C, 3) float64 drawn model point of each match.
    ends:         (C, 3) float64 matched scan point.
    agrees:       (C,) bool the match agrees with a registered instance of the model.
    """

    label: str
    model_name: str
    model_points: np.ndarray
    model_shift: np.ndarray
    starts: np.ndarray
    ends: np.ndarray
    agrees: np.ndarray


AGREE_COLOR, DISAGREE_COLOR = (0.173, 0.627, 0.173), (0.6, 0.6, 0.6)


def correspondence_entities(view: CorrespondenceView) -> SceneUpdate:
    """foxglove.SceneUpdate: one LINE_LIST entity of the view's matches, in the scene frame."""
    segments = np.stack([view.starts, view.ends], axis=1).reshape(-1, 3)  # (2C, 3): 0-1, 2-3, ...
    colors = np.where(np.repeat(view.agrees, 2)[:, None], AGREE_COLOR, DISAGREE_COLOR)
    line = LinePrimitive(type=LinePrimitiveLineType.LineList, pose=_identity_pose(), thickness=1.0,
                         scale_invariant=True,  # pixels
                         points=_points(np.round(segments, 4)), color=_color(DISAGREE_COLOR),
                         colors=[_color(rgb) for rgb in colors.tolist()])
    metadata = [KeyValuePair(key="model", value=view.model_name),
                KeyValuePair(key="matches", value=str(len(view.agrees))),
                KeyValuePair(key="agreeing", value=str(int(view.agrees.sum()))),
                KeyValuePair(key="model_shift_m", value=" ".join(repr(float(v)) for v in view.model_shift))]
    return SceneUpdate(entities=[_entity(f"{view.label}/{view.model_name}", FRAME, frame_locked=False,
                                         metadata=metadata, lines=[line])])


def scene_mcap(scan: PointCloud, names: list[str], colors: np.ndarray, registrations: Registrations,
               meshes: list[tuple[np.ndarray, np.ndarray]], mesh_index: np.ndarray, model_names: list[str],
               views: list[CorrespondenceView] = (), linked=None,
               link_meshes: list[tuple[np.ndarray, np.ndarray]] | None = None) -> bytes:
    """The scene.mcap bytes (module docstring), written by the Foxglove SDK's MCAP writer.

    scan: the cloud to show (already subsampled); names / colors: per instance;
    registrations: the J instances; meshes: per model, its (decimated) vertices and faces;
    mesh_index: (J,) model of each instance; views: correspondence sets to draw; linked: the
    instances drawn link by link, with their (decimated) link_meshes.
    """
    # A context of its own: the SDK's global one would also send these messages to any other
    # sink of the process (a live Foxglove server), and its channels would outlive the file.
    context = foxglove.Context()
    stream = io.BytesIO()
    # One compression thread: the zstd output is then the same bytes on every machine.
    options = MCAPWriteOptions(compression=MCAPCompression.Zstd, profile="", compression_threads=0)
    writer = foxglove.open_mcap(stream, context=context, writer_options=options)
    try:
        writer.write_metadata(METADATA_NAME, {"units": "m", "frame": FRAME, "model": ",".join(model_names),
                                              "instances": str(len(names))})
        PointCloudChannel(SCAN_TOPIC, context=context).log(point_cloud(scan), log_time=0)
        transforms = FrameTransformChannel(TF_TOPIC, context=context)
        for name, transform in zip(names, registrations.transforms):
            transforms.log(frame_transform(name, transform), log_time=0)
        if linked is not None:
            links, parent = linked.kinematics.link_names, linked.link_parent()
            for k, row in enumerate(linked.rows):
                name, local = names[row], linked.local_transforms(k, registrations.transforms[row])
                for link in range(len(links)):
                    above = name if parent[link] < 0 else f"{name}/{links[parent[link]]}"
                    transforms.log(frame_transform(f"{name}/{links[link]}", local[link], above), log_time=0)
        SceneUpdateChannel(MODELS_TOPIC, context=context).log(
            scene_entities(names, colors, registrations, meshes, mesh_index, model_names, linked, link_meshes),
            log_time=0)
        line_channels: dict[str, SceneUpdateChannel] = {}
        for view in views:
            topic = f"{CORRESPONDENCES_TOPIC}/{view.label}"
            # Relative to a rounded centre in the message pose: world coordinates of a
            # georeferenced scan would lose millimetres as float32.
            centre = np.round(view.model_points.mean(axis=0), 0) if len(view.model_points) else np.zeros(3)
            model_cloud = PointCloud((view.model_points - centre).astype(np.float32), origin=centre)
            PointCloudChannel(f"{topic}/{view.model_name}", context=context).log(point_cloud(model_cloud), log_time=0)
            if topic not in line_channels:
                line_channels[topic] = SceneUpdateChannel(topic, context=context)
            line_channels[topic].log(correspondence_entities(view), log_time=0)
    finally:
        writer.close()
    return stream.getvalue()
