"""Tests of the rosbag2/MCAP bag format: msgdefs (hashes, CDR), BagWriter and read_bag."""

from __future__ import annotations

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

from nfodd_bringup import msgdefs
from nfodd_bringup.bag import BagError, BagWriter, read_bag
from nfodd_common import topics as T

FLOAT_TOPICS = list(T.PER_SAMPLE_TOPICS)
N = 6000
CUSTOM = {"scenario": "tracking", "scenario_params": json.dumps({"name": "tracking"}),
          "seed": "7", "backend": "inprocess"}


def _typestore():
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    ts = get_typestore(Stores.ROS2_JAZZY)
    ts.register(get_types_from_msg(msgdefs.MSG_TEXT[msgdefs.FILTER_WEIGHTS], msgdefs.FILTER_WEIGHTS))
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
        w.add_topic(T.FLOW_CREDIT, msgdefs.UINT64, "default")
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
# msgdefs

def test_type_hashes_match_jazzy():
    for name, expected in msgdefs.JAZZY_TYPE_HASHES.items():
        assert msgdefs.type_hash(name) == expected, name
    assert msgdefs.type_hash(msgdefs.FLOAT64) == \
        "RIHS01_705ba9c3d1a09df43737eb67095534de36fd426c0587779bda2bc51fe790182a"


def test_filter_weights_hash_matches_rosbags():
    ts = _typestore()
    assert msgdefs.type_hash(msgdefs.FILTER_WEIGHTS) == ts.hash_rihs01(msgdefs.FILTER_WEIGHTS)
    for name in msgdefs.JAZZY_TYPE_HASHES:
        assert ts.hash_rihs01(name) == msgdefs.type_hash(name)


def test_installed_type_description_json_if_present():
    """Where a ROS install ships share/<pkg>/msg/<Type>.json, our hash must equal it."""
    prefixes = [Path(sys.prefix) / "share", Path("/opt/ros/jazzy/share"),
                Path(__file__).resolve().parents[1] / "install" / "nfodd_interfaces" / "share"]
    found = 0
    for name in msgdefs.JAZZY_TYPE_HASHES:
        pkg, _, typ = name.split("/")
        cands = [p / pkg / "msg" / f"{typ}.json" for p in prefixes]
        js = next((c for c in cands if c.exists()), cands[0])
        prefix = js.parents[2]
        if js.exists():
            found += 1
            hashes = {h["type_name"]: h["hash_string"]
                      for h in json.loads(js.read_text())["type_hashes"]}
            assert hashes[name] == msgdefs.type_hash(name)
            msg = prefix / pkg / "msg" / f"{typ}.msg"
            if msg.exists():
                assert msg.read_text() == msgdefs.MSG_TEXT[name]
    if not found:
        pytest.skip("no installed type description JSON files")


def test_full_definition_layout():
    text = msgdefs.full_definition(msgdefs.FILTER_WEIGHTS)
    sep = "\n" + "=" * 80 + "\n"
    parts = text.split(sep)
    assert parts[0] == msgdefs.MSG_TEXT[msgdefs.FILTER_WEIGHTS]
    assert parts[1] == "MSG: std_msgs/Header\n" + msgdefs.MSG_TEXT[msgdefs.HEADER]
    assert parts[2] == "MSG: builtin_interfaces/Time\n" + msgdefs.MSG_TEXT[msgdefs.TIME]
    assert msgdefs.full_definition(msgdefs.FLOAT64) == msgdefs.MSG_TEXT[msgdefs.FLOAT64]
    diag = msgdefs.full_definition(msgdefs.DIAGNOSTIC_ARRAY)
    assert [p.split("\n", 1)[0] for p in diag.split(sep)[1:]] == [
        "MSG: diagnostic_msgs/DiagnosticStatus", "MSG: diagnostic_msgs/KeyValue",
        "MSG: std_msgs/Header", "MSG: builtin_interfaces/Time"]


def test_cdr_codecs_against_rosbags():
    ts = _typestore()
    for v in (0.0, -1.5, 1e300, float("inf")):
        b = msgdefs.encode_float64(v)
        assert len(b) == 12 and b[:4] == b"\x00\x01\x00\x00"
        assert ts.deserialize_cdr(b, msgdefs.FLOAT64).data == v
        assert msgdefs.decode_float64(b) == v
        Float64 = ts.types[msgdefs.FLOAT64]
        assert ts.serialize_cdr(Float64(data=v), msgdefs.FLOAT64) == b
    for n in (0, 1, 3, 100):
        for fid in ("", "a", "abcd"):
            w = np.linspace(-1, 1, n)
            b = msgdefs.encode_filter_weights(12345, w, frame_id=fid)
            m = ts.deserialize_cdr(b, msgdefs.FILTER_WEIGHTS)
            assert m.sample_index == 12345 and m.header.frame_id == fid
            assert m.header.stamp.sec == 1 and m.header.stamp.nanosec == 234_500_000
            np.testing.assert_array_equal(m.weights, w)
            assert ts.serialize_cdr(m, msgdefs.FILTER_WEIGHTS) == b
            stamp, k, f, w2 = msgdefs.decode_filter_weights(b)
            assert (stamp, k, f) == (1_234_500_000, 12345, fid)
            np.testing.assert_array_equal(w2, w)
    assert msgdefs.decode_uint64(msgdefs.encode_uint64(2**63 + 5)) == 2**63 + 5


# ---------------------------------------------------------------------------------------------
# writer vs third-party readers

def test_rosbags_reader_opens_bag(bag):
    from rosbags.rosbag2 import Reader
    path, vals = bag
    ts = _typestore()
    with Reader(path) as r:
        conns = {c.topic: c for c in r.connections}
        for t in FLOAT_TOPICS:
            assert conns[t].msgtype == msgdefs.FLOAT64
            assert conns[t].msgcount == N
        assert conns[T.MODEL_WEIGHTS].msgtype == msgdefs.FILTER_WEIGHTS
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
        assert s.statistics.message_count == N * len(FLOAT_TOPICS) + 2 * (N // 100) + 2 * (N // 1000)
        assert len(s.chunk_indexes) > 3
        for sch in s.schemas.values():
            assert sch.encoding == "ros2msg"
            assert sch.data.decode() == msgdefs.full_definition(sch.name)
        for ch in s.channels.values():
            assert ch.message_encoding == "cdr"
            assert set(ch.metadata) >= {"offered_qos_profiles", "topic_type_hash"}
            qos = yaml.safe_load(ch.metadata["offered_qos_profiles"])
            assert isinstance(qos, list) and qos[0]["reliability"] in (1, 2)
            assert ch.metadata["topic_type_hash"] == msgdefs.type_hash(s.schemas[ch.schema_id].name)
        per = {}
        for sch, ch, msg in r.iter_messages(log_time_order=True):
            i = per.get(ch.topic, 0)
            if ch.topic in vals:
                assert msg.log_time == msg.publish_time == i * 100_000
                assert msgdefs.decode_float64(msg.data) == vals[ch.topic][i]
            per[ch.topic] = i + 1
        assert all(per[t] == N for t in FLOAT_TOPICS)
        meta = {m.name: m.metadata for m in r.iter_metadata()}
        assert meta["nfodd"] == CUSTOM
        assert "serialized_metadata" in meta["rosbag2"]


def test_metadata_yaml(bag):
    path, _ = bag
    info = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 8 and info["storage_identifier"] == "mcap"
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
        assert isinstance(yaml.safe_load(md["offered_qos_profiles"]), list)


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
            assert d.topics[t] == msgdefs.FLOAT64
        k, w = d.weights[T.MODEL_WEIGHTS]
        np.testing.assert_array_equal(k, np.arange(0, N, 100))
        assert w.shape == (N // 100, 100)
        np.testing.assert_array_equal(w[3], _weights(300))
        np.testing.assert_array_equal(d.weights[T.CONTROLLER_WEIGHTS][1][5], -_weights(500))
        np.testing.assert_array_equal(d.uint64[T.FLOW_CREDIT], np.arange(0, N, 1000))
        clock = d.other[T.CLOCK]  # 12-byte messages of a non-numeric type
        assert [lt for lt, _ in clock] == list(range(0, N * 100_000, 1000 * 100_000))
        assert all(b == msgdefs.encode_clock(lt) for lt, b in clock)


def test_read_bag_reads_a_bag_written_by_rosbags(tmp_path):
    from rosbags.rosbag2 import StoragePlugin, Writer
    ts = _typestore()
    Float64 = ts.types[msgdefs.FLOAT64]
    p = tmp_path / "foreign"
    vals = np.random.default_rng(5).normal(size=500)
    with Writer(p, version=8, storage_plugin=StoragePlugin.MCAP) as w:
        c1 = w.add_connection("/a", msgdefs.FLOAT64, typestore=ts)
        c2 = w.add_connection("/w", msgdefs.FILTER_WEIGHTS, typestore=ts)
        for k, v in enumerate(vals):
            w.write(c1, k * 100_000 + 7, ts.serialize_cdr(Float64(data=float(v)), msgdefs.FLOAT64))
            if k % 50 == 0:
                w.write(c2, k * 100_000, msgdefs.encode_filter_weights(k, [k, 1.0]))
    d = read_bag(p)
    assert not d.truncated
    np.testing.assert_array_equal(d.float64["/a"], vals)
    np.testing.assert_array_equal(d.log_time_ns["/a"], np.arange(500) * 100_000 + 7)
    np.testing.assert_array_equal(d.weights["/w"][0], np.arange(0, 500, 50))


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
