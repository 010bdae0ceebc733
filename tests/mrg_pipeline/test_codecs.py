import io
import json

import numpy as np
import pytest
from mcap.reader import make_reader

from mrg_pipeline.artefacts import (
    Correspondences, FileBundle, GroundTruth, InstanceHypotheses, Metrics, PointCloud, Registrations, TriangleMesh,
)
from mrg_pipeline.codecs import CorruptEntryError, read_artefacts, read_metadata, write_artefacts


def _roundtrip(tmp_path, artefacts, metadata=None):
    path = tmp_path / "entry.mcap"
    with open(path, "wb") as stream:
        write_artefacts(stream, artefacts, metadata or {"stage": "s", "key": "k"})
    return path, read_artefacts(path, {port: type(value) for port, value in artefacts.items()})


def test_every_type_roundtrips_exactly(tmp_path):
    rng = np.random.default_rng(0)
    cloud = PointCloud(rng.normal(size=(50, 3)), normals=rng.normal(size=(50, 3)),
                       colors=rng.integers(0, 255, (50, 3)), labels=rng.integers(-1, 4, 50),
                       origin=[1.0e6, 2.0e6, 10.0])
    transforms = np.repeat(np.eye(4)[None], 2, axis=0)
    transforms[1, :3, 3] = [1.5, -2.0, 0.25]
    artefacts = {
        "cloud": cloud,
        "bare": PointCloud(rng.normal(size=(7, 3))),
        "mesh": TriangleMesh(rng.normal(size=(4, 3)), [[0, 1, 2], [1, 2, 3]], name="ur10"),
        "matches": Correspondences([0, 1, 2], [5, 4, 3], [0.9, 0.5, 0.1]),
        "hypotheses": InstanceHypotheses(transforms, [0.5, 0.2], [10, 3]),
        "registrations": Registrations(transforms, [0.9, 0.8], [0.6, 0.5], [0.003, 0.004], [100, 90]),
        "truth": GroundTruth(transforms, [0.7, 0.4]),
        "metrics": Metrics({"recall": 1.0}, [0.5, np.nan], [0.01, np.nan], [0, -1]),
        "files": FileBundle({"instances.json": b"{}", "scene.glb": b"\x00\x01"}),
    }
    _, loaded = _roundtrip(tmp_path, artefacts)
    np.testing.assert_array_equal(loaded["cloud"].points, cloud.points)
    np.testing.assert_array_equal(loaded["cloud"].normals, cloud.normals)
    np.testing.assert_array_equal(loaded["cloud"].colors, cloud.colors)
    np.testing.assert_array_equal(loaded["cloud"].labels, cloud.labels)
    np.testing.assert_array_equal(loaded["cloud"].origin, cloud.origin)
    assert loaded["bare"].normals is None and loaded["bare"].labels is None
    assert loaded["mesh"].name == "ur10" and loaded["mesh"].faces.tolist() == [[0, 1, 2], [1, 2, 3]]
    np.testing.assert_array_equal(loaded["matches"].scene_rows, [5, 4, 3])
    np.testing.assert_array_equal(loaded["registrations"].transforms, transforms)
    np.testing.assert_array_equal(loaded["truth"].visible_fraction, [0.7, 0.4])
    assert loaded["metrics"].scalars == {"recall": 1.0}
    assert np.isnan(loaded["metrics"].rotation_error_deg[1])
    assert loaded["files"].files == {"instances.json": b"{}", "scene.glb": b"\x00\x01"}


def test_point_cloud_is_a_foxglove_point_cloud_and_poses_have_frame_transforms(tmp_path):
    cloud = PointCloud(np.ones((3, 3)), labels=[0, 1, 2])
    registrations = Registrations(np.eye(4)[None], [1.0], [1.0], [0.0], [3])
    path, _ = _roundtrip(tmp_path, {"scene": cloud, "registrations": registrations})
    with open(path, "rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        schemas = {schema.name for schema in summary.schemas.values()}
        assert {"foxglove.PointCloud", "foxglove.FrameTransform", "mrg.Registrations"} <= schemas
        chunk_compression = {index.compression for index in summary.chunk_indexes}
        assert chunk_compression == {"zstd"}
        messages = {channel.topic: json.loads(message.data) for _, channel, message in reader.iter_messages()}
    point_message = messages["/scene"]
    assert point_message["point_stride"] == 16
    assert [f["name"] for f in point_message["fields"]] == ["x", "y", "z", "label"]
    assert [f["type"] for f in point_message["fields"]] == [7, 7, 7, 6]
    assert messages["/registrations/tf"]["child_frame_id"] == "instance_01"


def test_metadata_is_recorded(tmp_path):
    path, _ = _roundtrip(tmp_path, {"c": PointCloud(np.zeros((1, 3)))},
                         {"stage": "preprocess", "version": "1", "key": "abc", "config": {"voxel_size": 0.05}})
    metadata = read_metadata(path)
    assert metadata["stage"] == "preprocess" and metadata["key"] == "abc"
    assert metadata["config"] == {"voxel_size": 0.05} and metadata["ports"] == {"c": "PointCloud"}


@pytest.mark.parametrize("damage", ["truncate", "flip", "empty", "garbage"])
def test_damaged_files_are_detected(tmp_path, damage):
    rng = np.random.default_rng(1)
    path, _ = _roundtrip(tmp_path, {"c": PointCloud(rng.normal(size=(5000, 3)))})
    data = bytearray(path.read_bytes())
    if damage == "truncate":
        data = data[: len(data) // 2]
    elif damage == "flip":
        data[len(data) // 2] ^= 0xFF
    elif damage == "empty":
        data = bytearray()
    else:
        data = bytearray(b"not an mcap file at all" * 10)
    path.write_bytes(bytes(data))
    with pytest.raises(CorruptEntryError):
        read_artefacts(path, {"c": PointCloud})


def test_missing_port_is_corrupt(tmp_path):
    path, _ = _roundtrip(tmp_path, {"c": PointCloud(np.zeros((1, 3)))})
    with pytest.raises(CorruptEntryError, match="/d"):
        read_artefacts(path, {"d": PointCloud})


def test_write_to_stream_object():
    stream = io.BytesIO()
    write_artefacts(stream, {"c": PointCloud(np.zeros((2, 3)))}, {"stage": "s"})
    assert stream.getvalue().startswith(b"\x89MCAP0\r\n")
