"""Tests of the rosbag2/MCAP bag format: message types, BagWriter and read_bag."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from nfodd_bringup import bag as bagmod
from nfodd_bringup.bag import BagError, BagWriter, read_bag
from nfodd_bringup.bag import msgtypes
from nfodd_common import topics as T
from nfodd_common.cdr import decode_float64, encode_float64

FLOAT64 = "std_msgs/msg/Float64"
UINT64 = "std_msgs/msg/UInt64"
CLOCK = "rosgraph_msgs/msg/Clock"
FILTER_WEIGHTS = "nfodd_interfaces/msg/FilterWeights"
REPO = Path(__file__).resolve().parents[1]
FLOAT_TOPICS = list(T.PER_SAMPLE_TOPICS)
N = 6000
CUSTOM = {"scenario": "tracking", "scenario_params": json.dumps({"name": "tracking"}),
          "seed": "7", "backend": "inprocess"}

#: RIHS01 hashes as ROS 2 Jazzy ships them (share/<pkg>/msg/<Type>.json) and, for FilterWeights,
#: as rosidl_generator_type_description produced it in a colcon build of nfodd_interfaces.
JAZZY_TYPE_HASHES = {
    FILTER_WEIGHTS: "RIHS01_f631a92042a08a339c2072724a8826fe72b139dc588cce823576d64dbd8c24ce",
    FLOAT64: "RIHS01_705ba9c3d1a09df43737eb67095534de36fd426c0587779bda2bc51fe790182a",
    UINT64: "RIHS01_fbdc52018fc13755dce18024d1a671c856aa8b4aaf63adfb095b608f98e8c943",
    "std_msgs/msg/Header":
        "RIHS01_f49fb3ae2cf070f793645ff749683ac6b06203e41c891e17701b1cb597ce6a01",
    "builtin_interfaces/msg/Time":
        "RIHS01_b106235e25a4c5ed35098aa0a61a3ee9c9b18d197f398b0e4206cea9acf9c197",
    CLOCK: "RIHS01_692f7a66e93a3c83e71765d033b60349ba68023a8c689a79e48078bcb5c58564",
    "diagnostic_msgs/msg/DiagnosticArray":
        "RIHS01_5a8a36efb05fb25070fa0fb3810290c0e6cd4862b54a8fb975a1ee8dc55a333e",
    "diagnostic_msgs/msg/DiagnosticStatus":
        "RIHS01_b0e3e692ea2d54a8af2f4ef1930e81556a2db55216b771f8a7d2724ed47bf0e4",
    "diagnostic_msgs/msg/KeyValue":
        "RIHS01_d68081eaa540288c5440753baecef0c4e16e81a5f78ad68902ded5100413bb42",
}

#: SHA-256 of the ros2msg schema text of each type, as the hand-kept definitions that
#: nfodd used before (verbatim Jazzy .msg copies, assembled like rosbag2) produced it.
SCHEMA_TEXT_SHA256 = {
    FLOAT64: "b319b310779a5bc2e1f16a47a204236d5c231f2e9a9bf1555d6d098ae5aba625",
    UINT64: "3c2e946558706bf4afa6fca53dac6e19865c19629bf43b28a5e7bb5a9109eb58",
    "std_msgs/msg/Header": "afbdb214b935c1f48b81bb42855dc657be7f2e27ad83d5bbe8ad8aa8524ca46b",
    "builtin_interfaces/msg/Time":
        "dc5a01ddde3aecffee21eb24974fe77cc969f873218a2b1811aa0ac8a456b8bd",
    CLOCK: "c4a44c397f25493d150b5d44f598fbc9de74b48b3cbdebae698aff7b4037f6a7",
    "diagnostic_msgs/msg/DiagnosticArray":
        "01dbb8d55211eaed5bbaaad4e6972126610ff5d4a4b8917c2c26b5f1cbdd4c82",
    "diagnostic_msgs/msg/DiagnosticStatus":
        "77ad06afcba82c9307bd36f234e52f9caa04690b9b2850b8532e967762f098b8",
    "diagnostic_msgs/msg/KeyValue":
        "89f6d92c75fbf2d5381e8c3e3b5bf92bbf6dbdb9683a5a5a4433a79f59fe0d74",
    FILTER_WEIGHTS: "bf85fc589d259b062d3f5bc320ce4fcda3e8ddd0a6260e98bca5d769dea80d30",
}

#: FilterWeights CDR as the hand-written encoder nfodd used before produced it:
#: (sample_index, weights, frame_id) -> bytes (stamp = sample_index x 100 us).
FILTER_WEIGHTS_CDR = [
    (12345, [], "", "0001000001000000a02ffa0d0100000000000000393000000000000000000000"),
    (12345, [0.5, -1.25, 3.0], "a",
     "0001000001000000a02ffa0d020000006100000039300000000000000300000000000000"
     "000000000000e03f000000000000f4bf0000000000000840"),
    (7, [1.0], "abcd", "000100000000000060ae0a000500000061626364000000000000000007000000"
     "000000000100000000000000000000000000f03f"),
    (2**33 + 1, [2.0, -0.0], "frame",
     "00010000711b0d00a05c601b060000006672616d650000000000000001000000020000000200000000000000"
     "00000000000000400000000000000080"),
]


def _typestore():
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    ts = get_typestore(Stores.ROS2_JAZZY)
    text = (REPO / "src" / "nfodd_interfaces" / "msg" / "FilterWeights.msg").read_text()
    ts.register(get_types_from_msg(text, FILTER_WEIGHTS))
    return ts


def _values(n=N):
    rng = np.random.default_rng(42)
    return {t: rng.normal(0, 1000, n) for t in FLOAT_TOPICS}


def _weights(k):
    return np.sin(np.arange(100) * 0.1 + k * 1e-3)


def _write(path, n=N, chunk_size=64 * 1024, compression="zstd"):
    vals = _values(n)
    cols = [vals[t].tolist() for t in FLOAT_TOPICS]
    with BagWriter(path, custom_data=CUSTOM, chunk_size=chunk_size, compression=compression) as w:
        w.add_topic(T.FLOW_CREDIT, UINT64, "default")
        for k in range(n):
            for t, c in zip(FLOAT_TOPICS, cols):
                w.write_float64(t, k, c[k])
            if k % 100 == 0:
                w.write_filter_weights(T.MODEL_WEIGHTS, k, _weights(k))
                w.write_filter_weights(T.CONTROLLER_WEIGHTS, k, -_weights(k))
            if k % 1000 == 0:
                w.write_uint64(T.FLOW_CREDIT, k * 100_000, k)
                w.write_clock(k * 100_000)
    return vals


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    path = tmp_path_factory.mktemp("bags") / "run1"
    vals = _write(path)
    return path, vals


# ---------------------------------------------------------------------------------------------
# message types

def test_type_hashes_match_jazzy():
    for name, expected in JAZZY_TYPE_HASHES.items():
        assert msgtypes.type_hash(name) == expected, name
    assert msgtypes.type_hash("std_msgs/Float64") == JAZZY_TYPE_HASHES[FLOAT64]


def test_type_hashes_match_installed_type_description_json():
    """Check against the share/<pkg>/msg/<Type>.json rosidl installs next to each .msg."""
    for name in JAZZY_TYPE_HASHES:
        js = msgtypes.msg_file(name).with_suffix(".json")
        hashes = {h["type_name"]: h["hash_string"]
                  for h in json.loads(js.read_text())["type_hashes"]}
        assert hashes[name] == msgtypes.type_hash(name) == JAZZY_TYPE_HASHES[name]


def test_schema_text_unchanged():
    for name, digest in SCHEMA_TEXT_SHA256.items():
        assert hashlib.sha256(msgtypes.full_definition(name).encode()).hexdigest() == digest, name


def test_full_definition_layout():
    text = msgtypes.full_definition(FILTER_WEIGHTS)
    sep = "\n" + "=" * 80 + "\n"
    parts = text.split(sep)
    src = REPO / "src" / "nfodd_interfaces" / "msg" / "FilterWeights.msg"
    assert parts[0] == src.read_text()
    assert parts[1].startswith("MSG: std_msgs/Header\n# Standard metadata for higher-level")
    assert parts[1].endswith("\nstring frame_id\n")
    assert parts[2].startswith("MSG: builtin_interfaces/Time\n# This message communicates ROS")
    assert parts[2].endswith("\nuint32 nanosec\n")
    assert msgtypes.full_definition(FLOAT64).endswith("\n\nfloat64 data\n")
    diag = msgtypes.full_definition("diagnostic_msgs/msg/DiagnosticArray")
    assert [p.split("\n", 1)[0] for p in diag.split(sep)[1:]] == [
        "MSG: diagnostic_msgs/DiagnosticStatus", "MSG: diagnostic_msgs/KeyValue",
        "MSG: std_msgs/Header", "MSG: builtin_interfaces/Time"]


def test_unknown_type_is_a_one_line_bag_error(tmp_path):
    for name in ("no_such_pkg/msg/Thing", "not a type"):
        assert not msgtypes.is_known(name)
        with pytest.raises(BagError) as e:
            msgtypes.full_definition(name)
        assert "\n" not in str(e.value)
    with BagWriter(tmp_path / "b") as w:
        with pytest.raises(BagError, match="pass msgdef="):
            w.add_topic("/x", "no_such_pkg/msg/Thing")
        w.add_topic("/x", "no_such_pkg/msg/Thing", msgdef="int32 a\n")
        w.write_cdr("/x", 5, b"\x00\x01\x00\x00\x07\x00\x00\x00")
    d = read_bag(tmp_path / "b")
    assert d.topics == {"/x": "no_such_pkg/msg/Thing"}
    assert d.other["/x"] == [(5, b"\x00\x01\x00\x00\x07\x00\x00\x00")]


def test_filter_weights_cdr_unchanged():
    for k, w, fid, hexbytes in FILTER_WEIGHTS_CDR:
        b = msgtypes.encode_filter_weights(k, np.array(w), frame_id=fid)
        assert b.hex() == hexbytes
        stamp, k2, f2, w2 = msgtypes.decode_filter_weights(bytes.fromhex(hexbytes))
        assert (stamp, k2, f2) == (k * 100_000, k, fid)
        np.testing.assert_array_equal(w2, w)


def test_cdr_codecs_against_rosbags():
    ts = _typestore()
    for v in (0.0, -1.5, 1e300, float("inf")):
        b = encode_float64(v)
        assert len(b) == 12 and b[:4] == b"\x00\x01\x00\x00"
        assert ts.deserialize_cdr(b, FLOAT64).data == v
        assert decode_float64(b) == v
        Float64 = ts.types[FLOAT64]
        assert ts.serialize_cdr(Float64(data=v), FLOAT64) == b
    for n in (0, 1, 3, 100):
        for fid in ("", "a", "abcd"):
            w = np.linspace(-1, 1, n)
            b = msgtypes.encode_filter_weights(12345, w, frame_id=fid)
            m = ts.deserialize_cdr(b, FILTER_WEIGHTS)
            assert m.sample_index == 12345 and m.header.frame_id == fid
            assert m.header.stamp.sec == 1 and m.header.stamp.nanosec == 234_500_000
            np.testing.assert_array_equal(m.weights, w)
            big = bytes(ts.serialize_cdr(m, FILTER_WEIGHTS, little_endian=False))
            stamp, k, f, w2 = msgtypes.decode_filter_weights(big)
            assert (stamp, k, f) == (1_234_500_000, 12345, fid)
            np.testing.assert_array_equal(w2, w)
    clock = ts.deserialize_cdr(msgtypes.encode_clock(1_234_567_890_123), CLOCK).clock
    assert (clock.sec, clock.nanosec) == (1234, 567_890_123)


def test_public_names_of_the_bag_package():
    for name in ("BagWriter", "BagData", "BagError", "read_bag", "bag_summary", "qos_yaml",
                 "KEY_SCENARIO", "KEY_SCENARIO_PARAMS", "KEY_SEED", "KEY_BACKEND",
                 "KEY_WALL_CLOCK_S", "KEY_REAL_TIME_FACTOR", "KEY_TRUE_PLANT_FRD"):
        assert hasattr(bagmod, name), name
    assert bagmod.SAMPLE_PERIOD_NS == 100_000


# ---------------------------------------------------------------------------------------------
# writer vs third-party readers

def test_rosbags_reader_opens_bag(bag):
    from rosbags.rosbag2 import Reader
    path, vals = bag
    ts = _typestore()
    with Reader(path) as r:
        conns = {c.topic: c for c in r.connections}
        for t in FLOAT_TOPICS:
            assert conns[t].msgtype == FLOAT64
            assert conns[t].msgcount == N
            # the offered QoS parsed from the version 9 metadata (no UNKNOWN policy)
            (q,) = conns[t].ext.offered_qos_profiles
            assert (q.history.name, q.reliability.name, q.durability.name,
                    q.liveliness.name, q.depth) == ("KEEP_LAST", "RELIABLE", "VOLATILE",
                                                    "AUTOMATIC", 10000), q
        weights_qos = conns[T.MODEL_WEIGHTS].ext.offered_qos_profiles[0]
        assert weights_qos.durability.name == "TRANSIENT_LOCAL"
        assert conns[T.MODEL_WEIGHTS].msgtype == FILTER_WEIGHTS
        assert conns[T.MODEL_WEIGHTS].msgcount == N // 100
        assert conns[T.FLOW_CREDIT].msgcount == N // 1000
        got = {t: [] for t in FLOAT_TOPICS}
        weights = []
        for con, stamp, raw in r.messages():
            msg = ts.deserialize_cdr(raw, con.msgtype)
            if con.topic in got:
                assert stamp == len(got[con.topic]) * 100_000
                got[con.topic].append(msg.data)
            elif con.topic == T.MODEL_WEIGHTS:
                assert stamp == msg.sample_index * 100_000
                weights.append((msg.sample_index, msg.weights))
    for t in FLOAT_TOPICS:
        np.testing.assert_array_equal(np.array(got[t]), vals[t])
    assert [k for k, _ in weights] == list(range(0, N, 100))
    np.testing.assert_array_equal(weights[7][1], _weights(700))


def test_mcap_reader_sees_ros2_profile_and_channel_metadata(bag):
    from mcap.reader import make_reader
    path, vals = bag
    with open(path / "run1_0.mcap", "rb") as f:
        r = make_reader(f)
        assert r.get_header().profile == "ros2"
        s = r.get_summary()
        assert s.statistics.message_count == \
            N * len(FLOAT_TOPICS) + 2 * (N // 100) + 2 * (N // 1000)
        assert len(s.chunk_indexes) > 3
        for sch in s.schemas.values():
            assert sch.encoding == "ros2msg"
            assert hashlib.sha256(sch.data).hexdigest() == SCHEMA_TEXT_SHA256[sch.name]
        for ch in s.channels.values():
            assert ch.message_encoding == "cdr"
            assert set(ch.metadata) >= {"offered_qos_profiles", "topic_type_hash"}
            qos = yaml.safe_load(ch.metadata["offered_qos_profiles"])
            # rosbag2 Jazzy (metadata version 9): the policies by name
            assert isinstance(qos, list) and qos[0]["reliability"] in ("reliable", "best_effort")
            schema_name = s.schemas[ch.schema_id].name
            assert ch.metadata["topic_type_hash"] == JAZZY_TYPE_HASHES[schema_name]
        per = {}
        for sch, ch, msg in r.iter_messages(log_time_order=True):
            i = per.get(ch.topic, 0)
            if ch.topic in vals:
                assert msg.log_time == msg.publish_time == i * 100_000
                assert decode_float64(msg.data) == vals[ch.topic][i]
            per[ch.topic] = i + 1
        assert all(per[t] == N for t in FLOAT_TOPICS)
        meta = {m.name: m.metadata for m in r.iter_metadata()}
        assert meta["nfodd"] == CUSTOM
        assert "serialized_metadata" in meta["rosbag2"]


def test_metadata_yaml(bag):
    path, _ = bag
    info = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    # what rosbag2 Jazzy writes (bag_metadata.hpp: version 9; yaml.hpp: the field names)
    assert info["version"] == 9 and info["storage_identifier"] == "mcap"
    assert info["relative_file_paths"] == ["run1_0.mcap"]
    assert info["custom_data"] == CUSTOM
    assert info["ros_distro"] == "jazzy"
    assert info["starting_time"]["nanoseconds_since_epoch"] == 0
    assert info["duration"]["nanoseconds"] == (N - 1) * 100_000
    counts = {t["topic_metadata"]["name"]: t["message_count"]
              for t in info["topics_with_message_count"]}
    assert all(counts[t] == N for t in FLOAT_TOPICS)
    assert counts[T.MODEL_WEIGHTS] == N // 100
    assert info["message_count"] == sum(counts.values())
    assert info["files"][0]["message_count"] == info["message_count"]
    for t in info["topics_with_message_count"]:
        md = t["topic_metadata"]
        assert md["serialization_format"] == "cdr"
        assert md["type_description_hash"].startswith("RIHS01_")
        qos = md["offered_qos_profiles"]  # version 9: a YAML list, not a string
        assert isinstance(qos, list) and len(qos) == 1, qos
        assert set(qos[0]) == {"history", "depth", "reliability", "durability", "deadline",
                               "lifespan", "liveliness", "liveliness_lease_duration",
                               "avoid_ros_namespace_conventions"}
        assert qos[0]["history"] == "keep_last" and qos[0]["liveliness"] == "automatic"
        if md["name"] in FLOAT_TOPICS:  # as the publishers offer them (SAMPLE_QOS)
            assert qos[0]["reliability"] == "reliable" and qos[0]["durability"] == "volatile"
            assert qos[0]["liveliness_lease_duration"] == {"sec": 1, "nsec": 0}
    assert set(info) == {"version", "storage_identifier", "duration", "starting_time",
                         "message_count", "topics_with_message_count", "compression_format",
                         "compression_mode", "relative_file_paths", "files", "custom_data",
                         "ros_distro"}


# ---------------------------------------------------------------------------------------------
# read_bag

def test_read_bag_returns_what_was_written(bag):
    path, vals = bag
    for target in (path, path / "run1_0.mcap"):
        d = read_bag(target)
        assert not d.truncated and d.warnings == []
        assert d.custom_data == CUSTOM
        for t in FLOAT_TOPICS:
            np.testing.assert_array_equal(d.float64[t], vals[t])
            np.testing.assert_array_equal(d.log_time_ns[t], np.arange(N) * 100_000)
            assert d.topics[t] == FLOAT64
        k, w = d.weights[T.MODEL_WEIGHTS]
        np.testing.assert_array_equal(k, np.arange(0, N, 100))
        assert w.shape == (N // 100, 100)
        np.testing.assert_array_equal(w[3], _weights(300))
        np.testing.assert_array_equal(d.weights[T.CONTROLLER_WEIGHTS][1][5], -_weights(500))
        np.testing.assert_array_equal(d.uint64[T.FLOW_CREDIT], np.arange(0, N, 1000))
        clock = d.other[T.CLOCK]  # 12-byte messages of a non-numeric type
        assert [lt for lt, _ in clock] == list(range(0, N * 100_000, 1000 * 100_000))
        ts = _typestore()
        for lt, b in clock:
            c = ts.deserialize_cdr(b, CLOCK).clock
            assert c.sec * 1_000_000_000 + c.nanosec == lt


def test_read_bag_reads_a_bag_written_by_rosbags(tmp_path):
    from rosbags.rosbag2 import StoragePlugin, Writer
    ts = _typestore()
    Float64 = ts.types[FLOAT64]
    p = tmp_path / "foreign"
    vals = np.random.default_rng(5).normal(size=500)
    with Writer(p, version=8, storage_plugin=StoragePlugin.MCAP) as w:
        c1 = w.add_connection("/a", FLOAT64, typestore=ts)
        c2 = w.add_connection("/w", FILTER_WEIGHTS, typestore=ts)
        for k, v in enumerate(vals):
            w.write(c1, k * 100_000 + 7, ts.serialize_cdr(Float64(data=float(v)), FLOAT64))
            if k % 50 == 0:
                w.write(c2, k * 100_000, msgtypes.encode_filter_weights(k, [k, 1.0]))
    d = read_bag(p)
    assert not d.truncated
    np.testing.assert_array_equal(d.float64["/a"], vals)
    np.testing.assert_array_equal(d.log_time_ns["/a"], np.arange(500) * 100_000 + 7)
    np.testing.assert_array_equal(d.weights["/w"][0], np.arange(0, 500, 50))


def test_read_bag_reads_big_endian_cdr(tmp_path):
    """CDR_BE payloads (encapsulation 00 00) of all three decoded types, from rosbags."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    ts = _typestore()
    p = tmp_path / "big"
    vals = np.random.default_rng(6).normal(size=300)
    with Writer(p, version=8, storage_plugin=StoragePlugin.MCAP) as w:
        c1 = w.add_connection("/a", FLOAT64, typestore=ts)
        c2 = w.add_connection("/u", UINT64, typestore=ts)
        c3 = w.add_connection("/w", FILTER_WEIGHTS, typestore=ts)
        for k, v in enumerate(vals):
            t = k * 100_000
            w.write(c1, t, ts.serialize_cdr(ts.types[FLOAT64](data=float(v)), FLOAT64,
                                            little_endian=False))
            w.write(c2, t, ts.serialize_cdr(ts.types[UINT64](data=2**40 + k), UINT64,
                                            little_endian=False))
            if k % 100 == 0:
                m = ts.deserialize_cdr(msgtypes.encode_filter_weights(k, [k, -1.0]),
                                       FILTER_WEIGHTS)
                w.write(c3, t, ts.serialize_cdr(m, FILTER_WEIGHTS, little_endian=False))
    d = read_bag(p)
    np.testing.assert_array_equal(d.float64["/a"], vals)
    np.testing.assert_array_equal(d.uint64["/u"], 2**40 + np.arange(300))
    np.testing.assert_array_equal(d.weights["/w"][0], [0, 100, 200])
    np.testing.assert_array_equal(d.weights["/w"][1][2], [200.0, -1.0])


def test_read_bag_topic_filter_and_require(bag):
    path, vals = bag
    d = read_bag(path, topics=[T.LDV_FLYING_HEIGHT_NM, "/not/there"])
    assert list(d.float64) == [T.LDV_FLYING_HEIGHT_NM]
    np.testing.assert_array_equal(d.float64[T.LDV_FLYING_HEIGHT_NM], vals[T.LDV_FLYING_HEIGHT_NM])
    assert d.missing_topics == ["/not/there"]
    with pytest.raises(BagError) as e:
        read_bag(path, require_topics=["/not/there"])
    assert "/not/there" in str(e.value) and "\n" not in str(e.value)


def test_block_writer_and_uncompressed(tmp_path):
    vals = _values(3000)
    for comp in ("none", "lz4", "zstd"):
        p = tmp_path / f"blk_{comp}"
        with BagWriter(p, compression=comp, chunk_size=32 * 1024) as w:
            w.write_float64_block(0, vals)
        d = read_bag(p)
        for t in FLOAT_TOPICS:
            np.testing.assert_array_equal(d.float64[t], vals[t])
            np.testing.assert_array_equal(d.log_time_ns[t], np.arange(3000) * 100_000)


def test_chunk_records_interleave_by_log_time_and_index_every_record():
    from nfodd_bringup.bag import chunks
    from nfodd_bringup.bag.records import FIXED_REC, MESSAGE_HEAD_SIZE, read_message
    # two Float64 channels (one out of order), two other messages, one tying a Float64 time
    blocks = [(np.array([2, 0, 1]), np.array([2.0, 0.0, 1.0]), 1),
              (np.array([0, 1, 2]), np.array([10.0, 11.0, 12.0]), 2)]
    rec, lt, c = chunks.float64_records(blocks)
    assert lt.tolist() == [0, 0, 100_000, 100_000, 200_000, 200_000]
    assert c.tolist() == [1, 2, 1, 2, 1, 2]  # ties keep the block order
    assert rec["val"].tolist() == [0.0, 10.0, 1.0, 11.0, 2.0, 12.0]
    assert rec["seq"].tolist() == [0, 0, 1, 1, 2, 2]
    extras = [(50_000, 3, b"abc", 0), (100_000, 4, b"defgh", 7)]
    data, all_lt, all_ch, all_off = chunks.chunk_records(rec, lt, c, extras)
    assert len(data) == 6 * FIXED_REC.itemsize + 2 * MESSAGE_HEAD_SIZE + 3 + 5
    order = np.argsort(all_off)
    ends = list(all_off[order][1:]) + [len(data)]
    seen = [read_message(data, int(all_off[i]), int(e)) for i, e in zip(order, ends)]
    assert [(ch, t) for ch, t, _ in seen] == [(1, 0), (2, 0), (3, 50_000), (1, 100_000),
                                              (2, 100_000), (4, 100_000), (1, 200_000),
                                              (2, 200_000)]
    assert [p for ch, _, p in seen if ch > 2] == [b"abc", b"defgh"]
    assert [(int(all_ch[i]), int(all_lt[i])) for i in order] == [(ch, t) for ch, t, _ in seen]
    with pytest.raises(BagError, match="negative sample index"):
        chunks.float64_records([(np.array([-1]), np.array([0.0]), 1)])


def test_close_is_idempotent_and_writer_refuses_after(tmp_path):
    w = BagWriter(tmp_path / "b", custom_data={"a": "1"})
    w.write_float64(T.PZT_DRIVE, 0, 1.0)
    w.update_custom_data({"real_time_factor": "2.5"})
    w.close()
    w.close()
    with pytest.raises(BagError):
        w.write_float64(T.PZT_DRIVE, 1, 1.0)
    d = read_bag(tmp_path / "b")
    assert d.custom_data == {"a": "1", "real_time_factor": "2.5"}
    assert d.float64[T.PZT_DRIVE].tolist() == [1.0]
    with pytest.raises(BagError):
        BagWriter(tmp_path / "b")  # existing, non-empty


def test_empty_bag_reads_as_empty(tmp_path):
    BagWriter(tmp_path / "e").close()
    d = read_bag(tmp_path / "e")
    assert d.topics == {} and not d.truncated and d.float64 == {}


# ---------------------------------------------------------------------------------------------
# damaged bags

def test_truncated_in_a_later_chunk(tmp_path):
    from mcap.reader import make_reader
    p = tmp_path / "cut"
    vals = _write(p, n=4000, chunk_size=32 * 1024)
    f = p / "cut_0.mcap"
    with open(f, "rb") as fh:
        chunks = make_reader(fh).get_summary().chunk_indexes
    assert len(chunks) >= 6
    j = len(chunks) // 2
    cut = chunks[j].chunk_start_offset + chunks[j].chunk_length // 2
    data = f.read_bytes()[:cut]
    f.write_bytes(data)
    d = read_bag(p)
    assert d.truncated
    assert any("truncated" in w for w in d.warnings)
    assert d.end_time_ns == chunks[j - 1].message_end_time
    for t in FLOAT_TOPICS:
        got = d.float64[t]
        assert 0 < got.size < 4000
        np.testing.assert_array_equal(got, vals[t][:got.size])
        assert abs(got.size - (chunks[j - 1].message_end_time // 100_000 + 1)) <= 1
    assert d.custom_data == CUSTOM  # from metadata.yaml and the MCAP metadata record
    # cut inside the first chunk: topics known (channels precede chunks), no messages
    f.write_bytes(data[:chunks[0].chunk_start_offset + 20])
    d = read_bag(p)
    assert d.truncated and set(d.topics) >= set(FLOAT_TOPICS)
    assert all(v.size == 0 for v in d.float64.values())


def _record_offsets(data: bytes):
    """(opcode, offset) of each top-level record of an MCAP file."""
    pos, out = 8, []
    while pos + 9 <= len(data):
        op, ln = data[pos], int.from_bytes(data[pos + 1:pos + 9], "little")
        out.append((op, pos))
        pos += 9 + ln
    return out


def test_corrupt_schema_record_is_a_one_line_error(tmp_path, bag):
    src = bytearray((bag[0] / "run1_0.mcap").read_bytes())
    schema_at = next(pos for op, pos in _record_offsets(bytes(src)) if op == 0x03)
    src[schema_at + 11:schema_at + 15] = b"\xf0\xff\xff\x7f"  # the name's length prefix
    c = tmp_path / "badschema.mcap"
    c.write_bytes(bytes(src))
    assert "corrupt" in _one_line_error(c)


KILLED_WRITER = textwrap.dedent("""
    import sys
    import numpy as np
    from nfodd_bringup.bag import BagWriter
    from nfodd_common import topics as T
    names = list(T.PER_SAMPLE_TOPICS)
    w = BagWriter(sys.argv[1], custom_data={"scenario": "flying-height-800"}, chunk_size=16384,
                  fsync=False)
    for k in range(10**8):
        for i, t in enumerate(names):
            w.write_float64(t, k, k * 0.5 + i)
        if k % 100 == 0:
            w.write_filter_weights(T.MODEL_WEIGHTS, k, np.full(100, float(k)))
        if k == 3000:
            print("ready", flush=True)
""")


def test_killed_recorder_leaves_a_readable_bag(tmp_path):
    p = tmp_path / "killed"
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(sys.path)
    proc = subprocess.Popen([sys.executable, "-c", KILLED_WRITER, str(p)],
                            stdout=subprocess.PIPE, env=env)
    try:
        line = proc.stdout.readline()
        assert line.strip() == b"ready"
        time.sleep(0.2)
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert (p / "metadata.yaml").exists()
    d = read_bag(p)
    assert d.truncated and any("truncated" in w for w in d.warnings)
    assert d.custom_data["scenario"] == "flying-height-800"
    names = list(T.PER_SAMPLE_TOPICS)
    for i, t in enumerate(names):
        v = d.float64[t]
        assert v.size > 3000
        np.testing.assert_array_equal(v, np.arange(v.size) * 0.5 + i)
    k, w = d.weights[T.MODEL_WEIGHTS]
    np.testing.assert_array_equal(k, np.arange(k.size) * 100)
    np.testing.assert_array_equal(w[:, 0], k.astype(float))


def _one_line_error(target):
    with pytest.raises(BagError) as e:
        read_bag(target)
    msg = str(e.value)
    assert msg and "\n" not in msg
    return msg


def test_unreadable_bags_raise_bag_error(tmp_path, bag):
    assert "no such" in _one_line_error(tmp_path / "nope")
    (tmp_path / "emptydir").mkdir()
    assert "not a bag" in _one_line_error(tmp_path / "emptydir")
    z = tmp_path / "zero"
    z.mkdir()
    (z / "zero_0.mcap").write_bytes(b"")
    assert "empty" in _one_line_error(z)
    txt = tmp_path / "notes.mcap"
    txt.write_text("hello, this is not a bag\n" * 10)
    assert "not an MCAP" in _one_line_error(txt)
    src = (bag[0] / "run1_0.mcap").read_bytes()
    rng = np.random.default_rng(3)
    bad = bytearray(src)
    bad[8:4096] = rng.integers(0, 256, 4088, dtype=np.uint8).tobytes()
    c = tmp_path / "corrupt.mcap"
    c.write_bytes(bytes(bad))
    assert "corrupt" in _one_line_error(c)
    # corrupt compressed data in the first chunk
    from mcap.reader import make_reader
    with open(bag[0] / "run1_0.mcap", "rb") as fh:
        ci = make_reader(fh).get_summary().chunk_indexes[0]
    bad = bytearray(src)
    mid = ci.chunk_start_offset + ci.chunk_length // 2
    bad[mid:mid + 64] = b"\xff" * 64
    c.write_bytes(bytes(bad))
    assert "corrupt" in _one_line_error(c)
    sq = tmp_path / "sqlite"
    sq.mkdir()
    (sq / "metadata.yaml").write_text(yaml.safe_dump({"rosbag2_bagfile_information": {
        "version": 5, "storage_identifier": "sqlite3", "relative_file_paths": ["sqlite_0.db3"]}}))
    (sq / "sqlite_0.db3").write_bytes(b"SQLite format 3\x00")
    assert "sqlite3" in _one_line_error(sq)


# ---------------------------------------------------------------------------------------------
# a full disk: one BagError naming the file and its bytes, readable up to the last
# chunk, no stray metadata.yaml.tmp

class _FullDisk:
    """The writer's file, which takes ``room`` more bytes and then raises ENOSPC."""

    def __init__(self, f, room: int):
        self._f, self.room = f, room

    def write(self, data):
        import errno
        if self.room <= 0:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        n = self._f.write(memoryview(data)[:self.room])  # a short write, then the error
        self.room -= n
        return n

    def __getattr__(self, name):
        return getattr(self._f, name)


@pytest.mark.parametrize("frac", [0.0, 0.3, 0.71, 0.995])
def test_disk_full_is_one_bag_error_and_the_bag_stays_readable(tmp_path, monkeypatch, frac):
    full = tmp_path / "complete"
    _write(full)
    total = (full / "complete_0.mcap").stat().st_size
    import nfodd_bringup.bag.metadata as md
    real_write_meta = md.write_metadata_yaml
    room = {"left": None}

    def meta_on_full_disk(path, info, durable):  # metadata.yaml fails too once the disk is full
        if room["left"] is not None and room["left"].room <= 0:
            tmp = path.with_name(path.name + ".tmp")
            tmp.write_text("")  # what open() leaves behind before its write fails
            raise OSError(28, "No space left on device")
        real_write_meta(path, info, durable)

    monkeypatch.setattr(md, "write_metadata_yaml", meta_on_full_disk)
    real_init = BagWriter.__init__

    def init(self, *a, **kw):
        real_init(self, *a, **kw)
        room["start"] = self._f.tell()  # the header, written before the disk fills
        self._f = room["left"] = _FullDisk(self._f, int(frac * total))

    monkeypatch.setattr(BagWriter, "__init__", init)
    path = tmp_path / "full"
    with pytest.raises(BagError) as ei:
        _write(path)
    mcap = path / "full_0.mcap"
    size = mcap.stat().st_size
    msg = str(ei.value)
    assert "\n" not in msg and str(mcap) in msg and f"disk full after {size} bytes" in msg
    assert ei.value.__cause__ is None and ei.value.__suppress_context__
    assert size <= room["start"] + int(frac * total)
    assert sorted(p.name for p in path.iterdir()) == ["full_0.mcap", "metadata.yaml"]
    data = read_bag(path)
    assert data.truncated
    vals = _values()
    for t in FLOAT_TOPICS:
        got = data.float64.get(t, np.empty(0))
        assert np.array_equal(got, vals[t][:len(got)]), t
    if frac >= 0.7:
        assert len(data.float64[FLOAT_TOPICS[0]]) > 0


def test_metadata_template_is_pyyaml_text(tmp_path):
    """The writer's metadata.yaml template gives PyYAML's text for any counts and times."""
    from nfodd_bringup.bag import metadata as mdm
    topics = [mdm.TopicEntry(f"/t{i}", "std_msgs/msg/Float64", mdm.qos_yaml("sensor_reliable"),
                             "RIHS01_x", count=0) for i in range(3)]
    custom = {"scenario": "x", "note": "87654321098765000 is not a slot"}
    tpl = mdm.MetadataTemplate()
    for n, (t0, t1) in enumerate([(None, None), (0, 100_000), (5, 9_999_999_999_999)]):
        for i, t in enumerate(topics):
            t.count = 7 * n + i
        want = mdm.metadata_yaml_text(mdm.bagfile_information(
            "b_0.mcap", topics, 21 * n, t0, t1, custom))
        assert tpl.text(1, "b_0.mcap", topics, 21 * n, t0, t1, custom) == want
    custom["more"] = "y"  # a new key: the template is made again
    want = mdm.metadata_yaml_text(mdm.bagfile_information("b_0.mcap", topics, 3, 0, 0, custom))
    assert tpl.text(2, "b_0.mcap", topics, 3, 0, 0, custom) == want
