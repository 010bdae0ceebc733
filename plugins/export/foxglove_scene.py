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
             own frame (``frame_locked``): the model as a ``TriangleListPrimitive`` (indexed
             vertices, in the instance colour of the pictures), a billboard
             ``TextPrimitive`` with the instance name above it, and the registration's
             score, overlap, rmse and inlier count as entity metadata.

Why triangle lists and not a ``ModelPrimitive`` with an embedded GLB: glTF is Y-up and
viewers differ in whether they rotate it to Z-up; a triangle list has no such ambiguity.
Its JSON costs about 60 bytes per vertex per instance, so the mesh is decimated to
``max_faces`` for this file (the simulator's model.stl keeps more detail).

File metadata ``mrg_scene``: units, model name, instance count, frame.
Correspondences are not drawn: they are not an input of the export stages.
"""

from __future__ import annotations

import io
import json

import numpy as np
from mcap.writer import CompressionType, Writer

from mrg_pipeline.artefacts import PointCloud, Registrations
from mrg_pipeline.codecs import FOXGLOVE_FRAME_TRANSFORM_SCHEMA, codec_for
from mrg_pipeline.geometry import rotation_to_quaternion

FRAME = "scene"
SCAN_TOPIC, TF_TOPIC, MODELS_TOPIC = "/scan", "/tf", "/models"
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
                "lines": _ANY_ARRAY, "triangles": {"type": "array", "items": _TRIANGLES},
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


def scene_entities(names: list[str], colors: np.ndarray, registrations: Registrations,
                   vertices: np.ndarray, faces: np.ndarray) -> dict:
    """foxglove.SceneUpdate payload: one entity per instance (module docstring).

    vertices: (V, 3) float64 model coordinates, metres; faces: (F, 3) int64. Vertices are
    rounded to the micrometre: the shorter JSON halves the file, far below scan precision.
    """
    points = [{"x": x, "y": y, "z": z} for x, y, z in np.round(vertices, 6).tolist()]
    indices = faces.reshape(-1).tolist()
    # The label floats 10 % of the model's height above its top, over its footprint centre.
    low, high = (vertices.min(axis=0), vertices.max(axis=0)) if len(vertices) else (np.zeros(3), np.zeros(3))
    label_at = np.array([(low[0] + high[0]) / 2, (low[1] + high[1]) / 2, high[2] + 0.1 * (high[2] - low[2])])
    entities = []
    for index, (name, color) in enumerate(zip(names, colors)):
        entities.append({
            "timestamp": dict(_ZERO_TIME), "frame_id": name, "id": name,
            "lifetime": dict(_ZERO_TIME),  # zero: shown until replaced
            "frame_locked": True,  # follows its frame if a user edits the transform
            "metadata": _metadata(registrations, index),
            "arrows": [], "cubes": [], "spheres": [], "cylinders": [], "lines": [],
            "triangles": [{"pose": _IDENTITY_POSE, "points": points, "color": _color(color),
                           "colors": [], "indices": indices}],
            "texts": [{"pose": {"position": _vector(label_at), "orientation": _IDENTITY_POSE["orientation"]},
                       "billboard": True, "font_size": 18.0, "scale_invariant": True,  # pixels
                       "color": _color(color), "text": name}],
            "models": [],
        })
    return {"deletions": [], "entities": entities}


def scene_mcap(scan: PointCloud, names: list[str], colors: np.ndarray, registrations: Registrations,
               vertices: np.ndarray, faces: np.ndarray, model_name: str) -> bytes:
    """The scene.mcap bytes (module docstring): zstd chunks, CRCs, a summary with indexes.

    scan: the cloud to show (already subsampled); names / colors: per instance;
    registrations: the J instances; vertices / faces: the (decimated) model mesh.
    """
    stream = io.BytesIO()
    writer = Writer(stream, compression=CompressionType.ZSTD)
    writer.start(profile="", library="mrg_pipeline export_sim")
    writer.add_metadata(METADATA_NAME, {"units": "m", "frame": FRAME, "model": model_name,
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
        scene_entities(names, colors, registrations, vertices, faces))
    writer.finish()
    return stream.getvalue()
