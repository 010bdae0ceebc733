"""``scene.mcap``: the registered scene as one MCAP file that opens in Foxglove.

Topics (JSON encoding, ``jsonschema`` schemas named as Foxglove's, all messages at log
time 0 since the scene is static):

``/scan``    ``foxglove.PointCloud`` in frame ``scene``: the input scan (randomly subsampled
             to at most ``max_points``), points relative to the scan origin (the message
             pose carries the origin, so georeferenced scans keep their precision);
             ``red``/``green``/``blue`` fields when the scan has colours. Encoded by the
             cache's own PointCloud codec (mrg_pipeline.codecs).
``/tf``      one ``foxglove.FrameTransform`` per instance: parent ``scene``, child
             ``<model>_NN``, translation and rotation = the instance's T.
``/models``  one ``foxglove.SceneUpdate`` with one entity per instance, in the instance's
             own frame (``frame_locked``): its model as a ``TriangleListPrimitive`` (indexed
             vertices, in the instance colour of the pictures), a billboard
             ``TextPrimitive`` with the instance name above it, and the registration's
             model, score, overlap, rmse and inlier count as entity metadata.
``/correspondences/<label>``  (a debugging view, when the export is given correspondences)
             one ``foxglove.SceneUpdate`` per correspondence set and model: the model's points
             (``/correspondences/<label>/model``, a ``foxglove.PointCloud``) shown beside the
             scan, shifted along x by ``model_offset``, and a ``LINE_LIST`` from each model
             point to its matched scan point, green when the match agrees with a registered
             instance of that model (within ``inlier_distance``), grey otherwise. Putative
             FPFH matches, MRG's coarse superpoint matches and its dense matches each get a
             label (``correspondence_labels``).

Why triangle lists and not a ``ModelPrimitive`` with an embedded GLB: glTF is Y-up and
viewers differ in whether they rotate it to Z-up; a triangle list has no such ambiguity.
Its JSON costs about 60 bytes per vertex per instance, so the mesh is decimated to
``max_faces`` for this file (the simulator's model.stl keeps more detail).

File metadata ``mrg_scene``: units, model names, instance count, frame.
"""

from __future__ import annotations

import io
import json
from dataclasses import dataclass

import numpy as np
from mcap.writer import CompressionType, Writer

from mrg_pipeline.artefacts import PointCloud, Registrations
from mrg_pipeline.codecs import FOXGLOVE_FRAME_TRANSFORM_SCHEMA, codec_for
from mrg_pipeline.geometry import rotation_to_quaternion

FRAME = "scene"
SCAN_TOPIC, TF_TOPIC, MODELS_TOPIC = "/scan", "/tf", "/models"
CORRESPONDENCES_TOPIC = "/correspondences"
METADATA_NAME = "mrg_scene"

# --- foxglove.SceneUpdate schema (the fields this file uses, as in Foxglove's schema) -------

_NUMBER = {"type": "number"}
_VECTOR3 = {"type": "object", "properties": {k: _NUMBER for k in "xyz"}}
_QUATERNION = {"type": "object", "properties": {k: _NUMBER for k in "xyzw"}}
_POSE = {"type": "object", "properties": {"position": _VECTOR3, "orientation": _QUATERNION}}
_COLOR = {"type": "object", "properties": {k: _NUMBER for k in "rgba"}}
_TIME = {"type": "object", "properties": {"sec": {"type": "integer", "minimum": 0},
                                          "nsec": {"type": "integer", "minimum": 0}}}
_DURATION = {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer", "minimum": 0}}}
_ANY_ARRAY = {"type": "array", "items": {"type": "object"}}
_TRIANGLES = {
    "title": "foxglove.TriangleListPrimitive", "type": "object",
    "properties": {"pose": _POSE, "points": {"type": "array", "items": _VECTOR3}, "color": _COLOR,
                   "colors": {"type": "array", "items": _COLOR},
                   "indices": {"type": "array", "items": {"type": "integer", "minimum": 0}}},
}
_LINES = {
    "title": "foxglove.LinePrimitive", "type": "object",
    "properties": {"type": {"type": "integer", "enum": [0, 1, 2]}, "pose": _POSE, "thickness": _NUMBER,
                   "scale_invariant": {"type": "boolean"}, "points": {"type": "array", "items": _VECTOR3},
                   "color": _COLOR, "colors": {"type": "array", "items": _COLOR},
                   "indices": {"type": "array", "items": {"type": "integer", "minimum": 0}}},
}
_TEXT = {
    "title": "foxglove.TextPrimitive", "type": "object",
    "properties": {"pose": _POSE, "billboard": {"type": "boolean"}, "font_size": _NUMBER,
                   "scale_invariant": {"type": "boolean"}, "color": _COLOR, "text": {"type": "string"}},
}
SCENE_UPDATE_SCHEMA = {
    "title": "foxglove.SceneUpdate",
    "description": "An update to the entities displayed in a 3D scene",
    "$comment": "Subset of https://github.com/foxglove/foxglove-sdk's schema: the fields mrg-pipeline writes",
    "type": "object",
    "properties": {
        "deletions": _ANY_ARRAY,
        "entities": {"type": "array", "items": {
            "title": "foxglove.SceneEntity", "type": "object",
            "properties": {
                "timestamp": _TIME, "frame_id": {"type": "string"}, "id": {"type": "string"},
                "lifetime": _DURATION, "frame_locked": {"type": "boolean"},
                "metadata": {"type": "array", "items": {"type": "object", "properties": {
                    "key": {"type": "string"}, "value": {"type": "string"}}}},
                "arrows": _ANY_ARRAY, "cubes": _ANY_ARRAY, "spheres": _ANY_ARRAY, "cylinders": _ANY_ARRAY,
                "lines": {"type": "array", "items": _LINES}, "triangles": {"type": "array", "items": _TRIANGLES},
                "texts": {"type": "array", "items": _TEXT}, "models": _ANY_ARRAY,
            },
        }},
    },
}

_ZERO_TIME = {"sec": 0, "nsec": 0}
_IDENTITY_POSE = {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}


def _vector(values) -> dict:
    return {"x": float(values[0]), "y": float(values[1]), "z": float(values[2])}


def _color(rgb, alpha: float = 1.0) -> dict:
    return {"r": float(rgb[0]), "g": float(rgb[1]), "b": float(rgb[2]), "a": float(alpha)}


def frame_transform(name: str, transform: np.ndarray) -> dict:
    """foxglove.FrameTransform payload: ``scene`` -> ``name`` for a (4, 4) world pose."""
    qx, qy, qz, qw = rotation_to_quaternion(transform[:3, :3])
    return {"timestamp": dict(_ZERO_TIME), "parent_frame_id": FRAME, "child_frame_id": name,
            "translation": _vector(transform[:3, 3]), "rotation": {"x": qx, "y": qy, "z": qz, "w": qw}}


def _metadata(registrations: Registrations, index: int) -> list[dict]:
    values = {"score": registrations.scores[index], "overlap": registrations.overlap[index],
              "rmse_m": registrations.rmse[index], "inlier_count": registrations.inlier_counts[index]}
    return [{"key": key, "value": repr(value.item())} for key, value in values.items()]


def _entity(entity_id: str, frame_id: str, **primitives) -> dict:
    entity = {"timestamp": dict(_ZERO_TIME), "frame_id": frame_id, "id": entity_id,
              "lifetime": dict(_ZERO_TIME),  # zero: shown until replaced
              "frame_locked": True,  # follows its frame if a user edits the transform
              "metadata": [], "arrows": [], "cubes": [], "spheres": [], "cylinders": [], "lines": [],
              "triangles": [], "texts": [], "models": []}
    entity.update(primitives)
    return entity


def scene_entities(names: list[str], colors: np.ndarray, registrations: Registrations,
                   meshes: list[tuple[np.ndarray, np.ndarray]], mesh_index: np.ndarray,
                   model_names: list[str] | None = None) -> dict:
    """foxglove.SceneUpdate payload: one entity per instance (module docstring).

    meshes: per model, vertices (V, 3) float64 model coordinates, metres, and faces (F, 3)
    int64; mesh_index: (J,) int64 model of each instance. Vertices are rounded to the
    micrometre: the shorter JSON halves the file, far below scan precision.
    """
    drawn = []
    for vertices, faces in meshes:
        points = [{"x": x, "y": y, "z": z} for x, y, z in np.round(vertices, 6).tolist()]
        # The label floats 10 % of the model's height above its top, over its footprint centre.
        low, high = (vertices.min(axis=0), vertices.max(axis=0)) if len(vertices) else (np.zeros(3), np.zeros(3))
        label_at = np.array([(low[0] + high[0]) / 2, (low[1] + high[1]) / 2, high[2] + 0.1 * (high[2] - low[2])])
        drawn.append((points, faces.reshape(-1).tolist(), label_at))
    entities = []
    for index, (name, color, mesh) in enumerate(zip(names, colors, np.asarray(mesh_index, np.int64))):
        points, indices, label_at = drawn[mesh]
        metadata = _metadata(registrations, index)
        if model_names is not None:
            metadata.insert(0, {"key": "model", "value": model_names[mesh]})
        entities.append(_entity(
            name, name, metadata=metadata,
            triangles=[{"pose": _IDENTITY_POSE, "points": points, "color": _color(color),
                        "colors": [], "indices": indices}],
            texts=[{"pose": {"position": _vector(label_at), "orientation": _IDENTITY_POSE["orientation"]},
                    "billboard": True, "font_size": 18.0, "scale_invariant": True,  # pixels
                    "color": _color(color), "text": name}],
        ))
    return {"deletions": [], "entities": entities}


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


def correspondence_entities(view: CorrespondenceView) -> dict:
    """foxglove.SceneUpdate payload: one LINE_LIST entity of the view's matches, in the scene frame."""
    segments = np.stack([view.starts, view.ends], axis=1).reshape(-1, 3)  # (2C, 3): 0-1, 2-3, ...
    colors = np.where(np.repeat(view.agrees, 2)[:, None], AGREE_COLOR, DISAGREE_COLOR)
    line = {"type": 2, "pose": _IDENTITY_POSE, "thickness": 1.0, "scale_invariant": True,  # pixels
            "points": [{"x": x, "y": y, "z": z} for x, y, z in np.round(segments, 4).tolist()],
            "color": _color(DISAGREE_COLOR),
            "colors": [_color(rgb) for rgb in colors.tolist()], "indices": []}
    metadata = [{"key": "model", "value": view.model_name}, {"key": "matches", "value": str(len(view.agrees))},
                {"key": "agreeing", "value": str(int(view.agrees.sum()))},
                {"key": "model_shift_m", "value": " ".join(repr(float(v)) for v in view.model_shift)}]
    return {"deletions": [], "entities": [_entity(f"{view.label}/{view.model_name}", FRAME, frame_locked=False,
                                                   metadata=metadata, lines=[line])]}


def scene_mcap(scan: PointCloud, names: list[str], colors: np.ndarray, registrations: Registrations,
               meshes: list[tuple[np.ndarray, np.ndarray]], mesh_index: np.ndarray, model_names: list[str],
               views: list[CorrespondenceView] = ()) -> bytes:
    """The scene.mcap bytes (module docstring): zstd chunks, CRCs, a summary with indexes.

    scan: the cloud to show (already subsampled); names / colors: per instance;
    registrations: the J instances; meshes: per model, its (decimated) vertices and faces;
    mesh_index: (J,) model of each instance; views: correspondence sets to draw.
    """
    stream = io.BytesIO()
    writer = Writer(stream, compression=CompressionType.ZSTD)
    writer.start(profile="", library="mrg_pipeline export_sim")
    writer.add_metadata(METADATA_NAME, {"units": "m", "frame": FRAME, "model": ",".join(model_names),
                                        "instances": str(len(names))})
    channels: dict[str, int] = {}

    def add(topic: str, schema_name: str, schema: dict, payload: dict) -> None:
        if topic not in channels:
            schema_id = writer.register_schema(schema_name, "jsonschema", json.dumps(schema).encode())
            channels[topic] = writer.register_channel(topic, "json", schema_id)
        writer.add_message(channels[topic], 0, json.dumps(payload, allow_nan=False).encode(), 0)

    (message,), _ = codec_for(PointCloud).encode(SCAN_TOPIC.lstrip("/"), scan)
    add(SCAN_TOPIC, message.schema_name, message.schema, message.payload)
    for name, transform in zip(names, registrations.transforms):
        add(TF_TOPIC, "foxglove.FrameTransform", FOXGLOVE_FRAME_TRANSFORM_SCHEMA, frame_transform(name, transform))
    add(MODELS_TOPIC, "foxglove.SceneUpdate", SCENE_UPDATE_SCHEMA,
        scene_entities(names, colors, registrations, meshes, mesh_index, model_names))
    for view in views:
        topic = f"{CORRESPONDENCES_TOPIC}/{view.label}"
        # Relative to a rounded centre in the message pose: world coordinates of a georeferenced
        # scan would lose millimetres as float32.
        centre = np.round(view.model_points.mean(axis=0), 0) if len(view.model_points) else np.zeros(3)
        model_cloud = PointCloud((view.model_points - centre).astype(np.float32), origin=centre)
        (message,), _ = codec_for(PointCloud).encode(f"{topic}/{view.model_name}".lstrip("/"), model_cloud)
        add(f"{topic}/{view.model_name}", message.schema_name, message.schema, message.payload)
        add(topic, "foxglove.SceneUpdate", SCENE_UPDATE_SCHEMA, correspondence_entities(view))
    writer.finish()
    return stream.getvalue()
