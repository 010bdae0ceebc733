"""export_sim's scene.mcap: written by the Foxglove SDK, every message decoded from the protobuf
schema the file carries and valid against Foxglove's official JSON schemas, read back by an
independent reader (the Python ``mcap`` package with ``mcap-protobuf-support``, which decodes with
Google's ``protobuf``) and by the official TypeScript one (``@mcap/core``, ``protobufjs``).

The schemas in ``foxglove_schemas/`` are copied from the npm package ``@foxglove/schemas`` (see
the README there). A protobuf message is checked against them in Foxglove's JSON form (the
mapping Foxglove's own JSON encoding uses: field names as in the schema, times as
``{sec, nsec}``, bytes as base64, enums as numbers, every field present). The TypeScript check
needs ``node`` and ``npm`` on PATH; it installs the pinned ``mcap_js/package-lock.json`` once
into a user cache directory (the npm registry is reachable on CI) and is skipped where it cannot.
"""

from __future__ import annotations

import base64
import hashlib
import io
import json
import os
import shutil
import subprocess
from pathlib import Path

import jsonschema
import numpy as np
import pytest
import trimesh
from google.protobuf.descriptor import FieldDescriptor
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from mrg_pipeline.artefacts import Correspondences, PointCloud, Registrations, TriangleMesh
from mrg_pipeline.codecs import codec_for
from mrg_pipeline.geometry import quaternion_to_rotation
from plugins.export.common import instance_colors
from plugins.export.foxglove_scene import METADATA_NAME
from plugins.export.sim import ExportSimConfig, export_sim

HERE = Path(__file__).resolve().parent
SCHEMAS = {path.stem: json.loads(path.read_text()) for path in (HERE / "foxglove_schemas").glob("*.json")}
TOPICS = {"/scan": "foxglove.PointCloud", "/tf": "foxglove.FrameTransform", "/models": "foxglove.SceneUpdate"}


def scene_mcap(registrations, scene, model, **config) -> bytes:
    return export_sim(ExportSimConfig(**config), registrations=registrations, scene=scene, model=model)[
        "files"].files["scene.mcap"]


def foxglove_json(message) -> dict:
    """A decoded protobuf message in Foxglove's JSON form (module docstring), every field present."""
    if message.DESCRIPTOR.full_name in ("google.protobuf.Timestamp", "google.protobuf.Duration"):
        return {"sec": message.seconds, "nsec": message.nanos}

    def value(field, item):
        if field.type == FieldDescriptor.TYPE_MESSAGE:
            return foxglove_json(item)
        if field.type == FieldDescriptor.TYPE_BYTES:
            return base64.b64encode(item).decode()
        return item

    document = {}
    for field in message.DESCRIPTOR.fields:
        item = getattr(message, field.name)
        repeated = field.is_repeated if hasattr(field, "is_repeated") else field.label == field.LABEL_REPEATED
        document[field.name] = [value(field, x) for x in item] if repeated else value(field, item)
    return document


def read_ours(data: bytes) -> dict:
    """Schemas, channels, messages (decoded protobuf, in Foxglove's JSON form) and metadata, by the
    Python mcap reader with CRC checks and its protobuf decoder (the schema from the file)."""
    reader = make_reader(io.BytesIO(data), validate_crcs=True, decoder_factories=[DecoderFactory()])
    summary = reader.get_summary()
    messages = [{"topic": channel.topic, "schema": schema.name, "encoding": channel.message_encoding,
                 "schema_encoding": schema.encoding, "proto_name": proto.DESCRIPTOR.full_name,
                 "log_time": message.log_time, "payload": foxglove_json(proto)}
                for schema, channel, message, proto in reader.iter_decoded_messages(log_time_order=False)]
    metadata = {record.name: dict(record.metadata) for record in reader.iter_metadata()}
    return {"summary": summary, "messages": messages, "metadata": metadata, "header": reader.get_header()}


def official_validator(schema_name: str) -> jsonschema.protocols.Validator:
    schema = SCHEMAS[schema_name.removeprefix("foxglove.")]
    cls = jsonschema.validators.validator_for(schema)
    cls.check_schema(schema)
    return cls(schema, format_checker=cls.FORMAT_CHECKER)


def test_vendored_schemas_are_the_official_ones():
    assert set(SCHEMAS) >= {"PointCloud", "FrameTransform", "SceneUpdate"}
    for name, schema in SCHEMAS.items():
        assert schema["title"] == f"foxglove.{name}" and "foxglove-sdk" in schema["$comment"]


def test_every_message_is_valid_against_the_official_schemas(scenes):
    document = read_ours(scene_mcap(scenes.make_registrations(), scenes.make_scene(colors=True), scenes.box_model()))
    assert document["header"].profile == "" and document["header"].library.startswith("foxglove-sdk-python/")
    counts = {}
    for message in document["messages"]:
        assert TOPICS[message["topic"]] == message["schema"] == message["proto_name"]
        assert message["encoding"] == "protobuf" and message["schema_encoding"] == "protobuf"
        official_validator(message["schema"]).validate(message["payload"])
        # The file's protobuf schema and the official JSON schema name the same fields.
        assert set(message["payload"]) == set(SCHEMAS[message["schema"].removeprefix("foxglove.")]["properties"])
        counts[message["topic"]] = counts.get(message["topic"], 0) + 1
    assert counts == {"/scan": 1, "/tf": 2, "/models": 1}
    assert document["metadata"][METADATA_NAME] == {"units": "m", "frame": "scene", "model": "ur10", "instances": "2"}


def test_scan_message_is_the_scan(scenes):
    origin = np.array([500_000.0, 5_400_000.0, 300.0])
    scene = scenes.make_scene(origin=origin, colors=True)
    document = read_ours(scene_mcap(scenes.make_registrations(origin=origin), scene, scenes.box_model()))
    (scan,) = [m["payload"] for m in document["messages"] if m["topic"] == "/scan"]
    assert scan["frame_id"] == "scene"
    assert scan["pose"]["position"] == {"x": origin[0], "y": origin[1], "z": origin[2]}
    assert {f["name"] for f in scan["fields"]} == {"x", "y", "z", "red", "green", "blue"}
    # Foxglove's numeric types: FLOAT32 = 7 for positions, UINT8 = 1 for colours.
    assert {f["name"]: f["type"] for f in scan["fields"]} == {"x": 7, "y": 7, "z": 7, "red": 1, "green": 1, "blue": 1}
    decoded = codec_for(PointCloud).decode("scan", {"/scan": [scan]}, {})
    np.testing.assert_array_equal(decoded.points, scene.points)
    np.testing.assert_array_equal(decoded.colors, scene.colors)
    np.testing.assert_array_equal(decoded.origin, origin)


def test_scan_is_subsampled_to_the_cap(scenes):
    scene = scenes.make_scene()
    document = read_ours(scene_mcap(scenes.make_registrations(), scene, scenes.box_model(), max_scan_points=500))
    (scan,) = [m["payload"] for m in document["messages"] if m["topic"] == "/scan"]
    points = codec_for(PointCloud).decode("scan", {"/scan": [scan]}, {}).points
    assert len(points) == 500
    # A subset of the scan's points, not new ones.
    keys = {row.tobytes() for row in scene.points}
    assert all(row.tobytes() in keys for row in points)


def test_frame_transforms_are_the_instance_poses(scenes):
    registrations = scenes.make_registrations()
    document = read_ours(scene_mcap(registrations, scenes.make_scene(), scenes.box_model()))
    transforms = [m["payload"] for m in document["messages"] if m["topic"] == "/tf"]
    assert [t["child_frame_id"] for t in transforms] == ["ur10_01", "ur10_02"]
    for transform, expected in zip(transforms, registrations.transforms):
        assert transform["parent_frame_id"] == "scene"
        t = transform["translation"]
        np.testing.assert_array_equal([t["x"], t["y"], t["z"]], expected[:3, 3])
        q = transform["rotation"]
        np.testing.assert_allclose(quaternion_to_rotation([q["x"], q["y"], q["z"], q["w"]]), expected[:3, :3],
                                   atol=1e-12)


def test_models_are_triangle_lists_in_the_instance_frames(scenes):
    registrations, model = scenes.make_registrations(), scenes.box_model()
    document = read_ours(scene_mcap(registrations, scenes.make_scene(), model))
    (update,) = [m["payload"] for m in document["messages"] if m["topic"] == "/models"]
    entities = update["entities"]
    assert [(e["id"], e["frame_id"]) for e in entities] == [("ur10_01", "ur10_01"), ("ur10_02", "ur10_02")]
    for index, entity in enumerate(entities):
        assert entity["frame_locked"] and entity["lifetime"] == {"sec": 0, "nsec": 0}
        (triangles,) = entity["triangles"]
        points = np.array([[p["x"], p["y"], p["z"]] for p in triangles["points"]])
        faces = np.array(triangles["indices"]).reshape(-1, 3)
        assert len(faces) == 12 and faces.max() < len(points)
        # The mesh in model coordinates (the frame carries the pose), to the micrometre.
        np.testing.assert_allclose(points[faces], model.vertices[model.faces], atol=1e-6)
        color = triangles["color"]
        np.testing.assert_allclose([color["r"], color["g"], color["b"]], instance_colors(2)[index])
        (text,) = entity["texts"]
        assert text["text"] == f"ur10_{index + 1:02d}" and text["billboard"]
        assert text["pose"]["position"]["z"] > 0.6  # above the model's top
        metadata = {item["key"]: item["value"] for item in entity["metadata"]}
        assert float(metadata["score"]) == registrations.scores[index]
        assert int(metadata["inlier_count"]) == registrations.inlier_counts[index]


def test_triangle_lists_are_decimated_for_the_viewer(scenes):
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.3)  # 5 120 faces
    document = read_ours(scene_mcap(scenes.make_registrations(), scenes.make_scene(),
                                    TriangleMesh(sphere.vertices, sphere.faces, name="ball"), max_view_faces=400))
    (update,) = [m["payload"] for m in document["messages"] if m["topic"] == "/models"]
    assert all(360 <= len(e["triangles"][0]["indices"]) // 3 <= 400 for e in update["entities"])


def test_empty_registrations_give_a_valid_file(scenes):
    document = read_ours(scene_mcap(Registrations.empty(), PointCloud(np.zeros((0, 3))), scenes.box_model()))
    topics = [m["topic"] for m in document["messages"]]
    assert topics == ["/scan", "/models"]
    for message in document["messages"]:
        official_validator(message["schema"]).validate(message["payload"])
    assert document["messages"][1]["payload"] == {"deletions": [], "entities": []}


def test_output_is_the_same_bytes_every_time(scenes):
    registrations, scene, model = scenes.make_registrations(), scenes.make_scene(colors=True), scenes.box_model()
    assert scene_mcap(registrations, scene, model) == scene_mcap(registrations, scene, model)


# --- the official TypeScript reader -------------------------------------------------------------

JS_DIR = HERE / "mcap_js"


@pytest.fixture(scope="session")
def mcap_js_modules() -> Path:
    """node_modules of mcap_js/ (pinned by its package-lock.json), installed once per lockfile."""
    if shutil.which("node") is None or shutil.which("npm") is None:
        pytest.skip("node and npm are not on PATH: no independent MCAP reader")
    lock = (JS_DIR / "package-lock.json").read_bytes()
    cache = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "mrg-pipeline"
    target = cache / f"mcap-js-{hashlib.sha256(lock).hexdigest()[:16]}"
    if not (target / "node_modules" / "@mcap" / "core").is_dir():
        staging = cache / f"{target.name}.{os.getpid()}"
        shutil.rmtree(staging, ignore_errors=True)
        staging.mkdir(parents=True)
        for name in ("package.json", "package-lock.json"):
            shutil.copy(JS_DIR / name, staging / name)
        try:
            subprocess.run(["npm", "ci", "--no-audit", "--no-fund", "--loglevel=error"], cwd=staging, check=True,
                           capture_output=True, timeout=300)
        except (subprocess.SubprocessError, OSError) as error:
            shutil.rmtree(staging, ignore_errors=True)
            pytest.skip(f"cannot install @mcap/core from the npm registry: {error}")
        try:
            staging.rename(target)  # atomic: a parallel session sees all or nothing
        except OSError:
            shutil.rmtree(staging, ignore_errors=True)  # another process got there first
    return target / "node_modules"


def read_typescript(path: Path, modules: Path) -> dict:
    completed = subprocess.run(["node", str(JS_DIR / "read_mcap.js"), str(path)], capture_output=True, text=True,
                               timeout=120, env={**os.environ, "NODE_PATH": str(modules)})
    assert completed.returncode == 0, completed.stderr
    return json.loads(completed.stdout)


def test_official_typescript_reader_reads_the_same_file(scenes, tmp_path, mcap_js_modules):
    data = scene_mcap(scenes.make_registrations(), scenes.make_scene(colors=True), scenes.box_model())
    path = tmp_path / "scene.mcap"
    path.write_bytes(data)
    theirs = read_typescript(path, mcap_js_modules)
    ours = read_ours(data)
    assert theirs["library"] == ours["header"].library
    assert theirs["schemas"] == {name: "protobuf" for name in TOPICS.values()}
    assert theirs["channels"] == {topic: {"schema": name, "encoding": "protobuf"} for topic, name in TOPICS.items()}
    assert [(m["topic"], m["logTime"], m["payload"]) for m in theirs["messages"]] == [
        (m["topic"], m["log_time"], m["payload"]) for m in ours["messages"]]
    assert theirs["metadata"] == ours["metadata"]
    # The streaming reader saw every record, chunks decompressed and CRC-checked.
    assert theirs["streamRecords"]["Message"] == len(ours["messages"]) == 4
    assert theirs["streamRecords"]["Header"] == theirs["streamRecords"]["Footer"] == 1
    assert base64.b64decode(theirs["messages"][0]["payload"]["data"])  # the scan's packed points survive


def _two_models_with_matches(scenes):
    """ur10 boxes at POSES plus a smaller 'ur5' box at one pose, and per model a putative match set:
    half of the ur10's matches are right (scan point = posed model point), the rest point elsewhere."""
    scene = scenes.make_scene(colors=True)
    ur10, ur5 = scenes.box_model(name="ur10"), scenes.box_model(name="ur5")
    ur5 = TriangleMesh(ur5.vertices * 0.5, ur5.faces, name="ur5")
    ur10_found = scenes.make_registrations()
    ur5_pose = np.eye(4)
    ur5_pose[:3, 3] = [3.0, 3.0, 0.0]
    ur5_found = Registrations(ur5_pose[None], [0.8], [0.7], [0.004], [50])
    source = PointCloud(ur10.vertices.copy())
    posed = source.points.astype(np.float64) @ ur10_found.transforms[0, :3, :3].T + ur10_found.transforms[0, :3, 3]
    target = PointCloud(np.concatenate([posed, posed + 5.0]).astype(np.float32))
    right = Correspondences(np.arange(8), np.arange(8), np.ones(8))
    wrong = Correspondences(np.arange(8), np.arange(8) + 8, np.ones(8))
    matches = Correspondences(np.r_[right.model_rows, wrong.model_rows], np.r_[right.scene_rows,
                              wrong.scene_rows], np.ones(16))
    ur5_matches = Correspondences(np.arange(4), np.arange(4) + 8, np.ones(4))
    return scene, [ur10_found, ur5_found], [ur10, ur5], [matches, ur5_matches], [source, PointCloud(ur5.vertices)], \
        [target, target]


def test_several_models_and_correspondence_lines_are_valid_foxglove(scenes):
    scene, found, models, matches, sources, targets = _two_models_with_matches(scenes)
    files = export_sim(ExportSimConfig(), registrations=found, scene=scene, model=models, correspondences=matches,
                       correspondence_model=sources, correspondence_scene=targets)["files"].files
    assert {"model_ur10.stl", "model_ur5.stl", "scene.xml", "scene.mcap"} <= set(files)
    document = read_ours(files["scene.mcap"])
    topics = {}
    for message in document["messages"]:
        official_validator(message["schema"]).validate(message["payload"])
        topics.setdefault(message["topic"], []).append(message)
    assert set(topics) == {"/scan", "/tf", "/models", "/correspondences/putative",
                           "/correspondences/putative/ur10", "/correspondences/putative/ur5"}
    assert [m["payload"]["child_frame_id"] for m in topics["/tf"]] == ["ur10_01", "ur10_02", "ur5_01"]
    entities = topics["/models"][0]["payload"]["entities"]
    # each instance draws its own model: the ur5 box is half the size
    sizes = [np.ptp([[p["x"], p["y"], p["z"]] for p in e["triangles"][0]["points"]], axis=0) for e in entities]
    np.testing.assert_allclose(sizes[2], sizes[0] / 2, atol=1e-6)
    assert {"key": "model", "value": "ur5"} in entities[2]["metadata"]
    lines = {m["payload"]["entities"][0]["id"]: m["payload"]["entities"][0] for m in topics["/correspondences/putative"]}
    ur10_lines = lines["putative/ur10"]["lines"][0]
    assert ur10_lines["type"] == 2 and len(ur10_lines["points"]) == 2 * 16
    green = [c["g"] > 0.6 and c["r"] < 0.2 for c in ur10_lines["colors"][::2]]
    assert green == [True] * 8 + [False] * 8  # the right matches agree with ur10_01, the wrong ones with nothing
    assert dict((d["key"], d["value"]) for d in lines["putative/ur10"]["metadata"])["agreeing"] == "8"
    # a line ends at its scan point; it starts at the model point shifted beside the scan
    shift = np.array([float(v) for v in dict((d["key"], d["value"]) for d in lines["putative/ur10"]["metadata"])[
        "model_shift_m"].split()])
    start, end = (np.array([ur10_lines["points"][i][k] for k in "xyz"]) for i in (0, 1))
    np.testing.assert_allclose(end, targets[0].points[0], atol=1e-4)
    np.testing.assert_allclose(start, sources[0].points[0] + shift, atol=1e-4)
    assert start[0] > scene.world_points()[:, 0].max()
    assert document["metadata"][METADATA_NAME]["model"] == "ur10,ur5"


def test_correspondence_inputs_must_line_up(scenes):
    scene, found, models, matches, sources, targets = _two_models_with_matches(scenes)
    with pytest.raises(ValueError, match=r"export_sim: 2 correspondences, 1 correspondence_model"):
        export_sim(ExportSimConfig(), registrations=found, scene=scene, model=models, correspondences=matches,
                   correspondence_model=sources[:1], correspondence_scene=targets)
    with pytest.raises(ValueError, match=r"2 registrations inputs for 1 models"):
        export_sim(ExportSimConfig(), registrations=found, scene=scene, model=models[:1])
    bad = [Correspondences([0], [999], [1.0]), matches[1]]
    with pytest.raises(ValueError, match=r"set 0 indexes past its clouds"):
        export_sim(ExportSimConfig(), registrations=found, scene=scene, model=models, correspondences=bad,
                   correspondence_model=sources, correspondence_scene=targets)


def test_official_typescript_reader_reads_several_models_and_lines(scenes, tmp_path, mcap_js_modules):
    scene, found, models, matches, sources, targets = _two_models_with_matches(scenes)
    data = export_sim(ExportSimConfig(), registrations=found, scene=scene, model=models, correspondences=matches,
                      correspondence_model=sources, correspondence_scene=targets)["files"].files["scene.mcap"]
    path = tmp_path / "scene.mcap"
    path.write_bytes(data)
    theirs, ours = read_typescript(path, mcap_js_modules), read_ours(data)
    assert [(m["topic"], m["payload"]) for m in theirs["messages"]] == [(m["topic"], m["payload"])
                                                                      for m in ours["messages"]]
    assert {"/correspondences/putative", "/correspondences/putative/ur5"} <= set(theirs["channels"])
    assert theirs["streamRecords"]["Message"] == len(ours["messages"])
