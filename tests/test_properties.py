"""Property-based tests (hypothesis) of the user-facing validators.

1. setpoint validation: any value is accepted iff it is a finite number in [100, 3000] nm;
2. parameter validation: ``from_mapping`` accepts a value iff it has the field's type and lies
   in its declared range (the oracle below is written from the rules, not from the code);
3. the bag reader on random truncations and bit flips of a small bag (Float64 topics, weight
   snapshots, guard events): a one-line BagError or a result (with warnings), never another
   exception, and never a wrong number, snapshot or event; the damage a random draw once found
   (a bit flip renaming topic /p/c to /p/b, which the reader merged into /p/b) and the other
   ways a file can name a channel twice are explicit regressions below.

Every property runs derandomized with no example database (``derandomize=True,
database=None``): a run draws the same examples on every machine and a failure found once is
never replayed from a stored file on later runs (tests/conftest.py loads the same profile).
"""

from __future__ import annotations

import dataclasses
import math
import re
import shutil
import struct
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from mcap.records import Channel, Schema

from nfodd_aic.controller import ControllerConfig, InverseController
from nfodd_aic.modeler import ModelerConfig
from nfodd_bringup.analyse import events_in_bag
from nfodd_bringup.bag import BagError, BagWriter, read_bag
from nfodd_bringup.bag.records import record_bytes
from nfodd_common import constants as C
from nfodd_common import topics as T
from nfodd_common.params import RUN_PARAMS, ConfigError, check_entry, describe, from_mapping
from nfodd_sensors.ldv import LdvConfig

SETTINGS = settings(max_examples=150, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.too_slow])

ANY_VALUE = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(min_value=-1e4, max_value=1e4),
    st.integers(min_value=-2**40, max_value=2**40),
    st.integers(min_value=-5, max_value=5000),
    st.booleans(),
    st.text(max_size=5),
    st.none(),
)


# ------------------------------------------------------------------------------- 1. setpoints
@SETTINGS
@given(value=st.one_of(ANY_VALUE, st.floats(min_value=50.0, max_value=3100.0)))
@example(value=100.0)  # the range's ends are in it, the next floats out (always tried)
@example(value=3000.0)
@example(value=math.nextafter(100.0, 0.0))
@example(value=math.nextafter(3000.0, math.inf))
@example(value=3000)
def test_setpoint_accepted_iff_finite_and_in_range(value):
    ctrl = InverseController(ControllerConfig())
    before = ctrl.setpoint_nm
    ok, msg = ctrl.set_setpoint(value)
    number = isinstance(value, (int, float)) and not isinstance(value, bool)
    expected = number and math.isfinite(value) and 100.0 <= value <= 3000.0
    if isinstance(value, bool):  # a node refuses a bool before this validator (its callback)
        return
    assert ok is expected, (value, msg)
    assert isinstance(msg, str) and msg and "\n" not in msg
    assert ctrl.setpoint_nm == (float(value) if expected else before)
    # the declared parameter range (param set at start, scenario files) is the same rule
    entry = next(d for d in describe(ControllerConfig) if d["name"] == "setpoint_nm")
    try:
        check_entry(entry, value)
        declared_ok = True
    except ConfigError:
        declared_ok = False
    assert declared_ok is expected
    assert (C.SETPOINT_MIN_NM, C.SETPOINT_MAX_NM) == (100.0, 3000.0)


# ------------------------------------------------------------------------------- 2. parameters
def _oracle(kind, lo, hi, value) -> bool:
    """The rules of nfodd_common.params, stated independently."""
    if kind is bool:
        return type(value) is bool
    if kind is str:
        return type(value) is str
    if kind is int:
        ok = type(value) is int
    elif kind is float:
        ok = type(value) in (int, float) and math.isfinite(value)
    else:
        return True
    return ok and (lo is None or value >= lo) and (hi is None or value <= hi)


CONFIGS = (ControllerConfig, ModelerConfig, LdvConfig)
FIELDS = [(cfg, f.name) for cfg in CONFIGS for f in dataclasses.fields(cfg)
          if type(f.default) in (bool, int, float)]


def _near_range(lo, hi):
    """Values at, inside and just outside a declared range (where mistakes live)."""
    edges = [v for v in (lo, hi) if v is not None]
    if not edges:
        return ANY_VALUE
    return st.sampled_from(edges).flatmap(lambda e: st.sampled_from(
        [e, e - 1, e + 1, float(e), float(e) - 1e-9, float(e) + 1e-9, int(e), -e]))


@st.composite
def field_and_value(draw):
    cfg, name = draw(st.sampled_from(FIELDS))
    f = next(x for x in dataclasses.fields(cfg) if x.name == name)
    lo, hi = f.metadata.get("lo"), f.metadata.get("hi")
    return cfg, f, draw(st.one_of(ANY_VALUE, _near_range(lo, hi)))


@SETTINGS
@given(fv=field_and_value())
def test_from_mapping_accepts_iff_right_type_and_in_range(fv):
    cfg, f, value = fv
    kind, lo, hi = type(f.default), f.metadata.get("lo"), f.metadata.get("hi")
    expected = _oracle(kind, lo, hi, value)
    try:
        got = from_mapping(cfg, {f.name: value})
    except ConfigError as exc:
        assert not expected, (cfg.__name__, f.name, value, exc)
        assert "\n" not in str(exc) and f.name in str(exc)
        return
    assert expected, (cfg.__name__, f.name, value)
    v = getattr(got, f.name)
    assert type(v) is kind and v == value  # an int for a float is that float


@SETTINGS
@given(d=st.sampled_from([d for d in RUN_PARAMS if d["type"] in (int, float)]), value=ANY_VALUE)
def test_run_parameters_accept_iff_right_type_and_in_range(d, value):
    expected = _oracle(d["type"], d["lo"], d["hi"], value)
    try:
        check_entry(d, value)
        ok = True
    except ConfigError:
        ok = False
    assert ok is expected, (d["name"], value)


# ------------------------------------------------------------------------------- 3. bag reader
N = 300
TOPICS = ("/p/a", "/p/b", "/p/c")
_DIR = Path(tempfile.mkdtemp(prefix="nfodd-prop-"))


def _values():
    rng = np.random.default_rng(7)
    return {t: rng.normal(0.0, 1000.0, N) for t in TOPICS}


#: a weights topic (a snapshot every 100 samples) and a guard event topic beside the Float64s
W_TOPIC = T.MODEL_WEIGHTS
E_TOPIC = T.AIC_CONTROLLER_GUARD
EVENTS = [(k, "freeze", "frozen", f"weight norm {k} > floor") for k in (50, 150, 250)]


def _snapshot(k: int) -> np.ndarray:
    return np.sin(np.arange(8) + 0.1 * k)


def _small_bag(compression: str) -> bytes:
    path = _DIR / f"src-{compression}"
    vals = _values()
    with BagWriter(path, chunk_size=2048, compression=compression, fsync=False) as w:
        for k in range(N):
            for t in TOPICS:
                w.write_float64(t, k, float(vals[t][k]))
            if k % 100 == 0:
                w.write_filter_weights(W_TOPIC, k, _snapshot(k))
            for ev in EVENTS:
                if ev[0] == k:
                    w.write_event(E_TOPIC, T.GUARD_EVENT_TYPE, k, action=ev[1], state=ev[2],
                                  reason=ev[3])
    return (path / f"{path.name}_0.mcap").read_bytes()


BAGS = {c: _small_bag(c) for c in ("none", "zstd")}
VALUES = _values()


@st.composite
def damaged(draw):
    comp = draw(st.sampled_from(sorted(BAGS)))
    data = bytearray(BAGS[comp])
    cut = draw(st.one_of(st.none(), st.integers(min_value=0, max_value=len(data))))
    if cut is not None:
        del data[cut:]
    for _ in range(draw(st.integers(min_value=0 if cut is not None else 1, max_value=4))):
        if not data:
            break
        i = draw(st.integers(min_value=0, max_value=len(data) - 1))
        data[i] ^= 1 << draw(st.integers(min_value=0, max_value=7))
    return comp, bytes(data)


_COUNT = [0]


@settings(max_examples=200, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(case=damaged())
def test_read_bag_on_a_damaged_file_is_one_line_or_right_numbers(case):
    comp, data = case
    _COUNT[0] += 1
    f = _DIR / f"case{_COUNT[0]}.mcap"
    f.write_bytes(data)
    try:
        try:
            out = read_bag(f)
        except BagError as exc:
            assert str(exc) and "\n" not in str(exc)
            return
        for w in out.warnings:
            assert "\n" not in w
        for t, got in out.float64.items():
            if t not in VALUES:
                continue  # a flipped topic name: not a number of a written topic
            k = out.log_time_ns[t] // 100_000  # log time = sample index x 100 us
            assert np.all((k >= 0) & (k < N)), t
            assert np.array_equal(got, VALUES[t][k]), (t, comp)
        if W_TOPIC in out.weights:  # every snapshot read is one written, at its sample
            idx, ws = out.weights[W_TOPIC]
            for k, row in zip(np.asarray(idx).tolist(), ws):
                assert k % 100 == 0 and np.array_equal(row, _snapshot(k)), (k, comp)
        if E_TOPIC in out.topics:  # every event decoded is one written (else a warning)
            for m in events_in_bag(out, E_TOPIC):
                got = (m["sample_index"], m["action"], m["state"], m["reason"])
                assert got in EVENTS, (got, comp)
            for w in out.warnings:
                assert "\n" not in w
    finally:
        f.unlink(missing_ok=True)


def teardown_module(module):
    shutil.rmtree(_DIR, ignore_errors=True)


def test_the_damage_strategy_can_produce_an_intact_prefix():
    """A cut at the full length with no flips reads back everything (the check can pass)."""
    f = _DIR / "intact.mcap"
    f.write_bytes(BAGS["zstd"])
    out = read_bag(f)
    assert all(np.array_equal(out.float64[t], VALUES[t]) for t in TOPICS)
    assert np.array_equal(out.weights[W_TOPIC][0], np.arange(0, N, 100))
    assert [(m["sample_index"], m["action"], m["state"], m["reason"])
            for m in events_in_bag(out, E_TOPIC)] == EVENTS
    assert pytest.approx(out.log_time_ns[TOPICS[0]][-1]) == (N - 1) * 100_000


# ----------------------------------------------------- 3b. the reader on channels named twice
_REC = struct.Struct("<BQ")


def _data_records(data: bytes):
    """(byte, opcode, body length) of every record from the header to the data-end record."""
    pos = 8
    while pos + 9 <= len(data):
        op, ln = _REC.unpack_from(data, pos)
        yield pos, op, ln
        if op == 0x0F:
            return
        pos += 9 + ln


def _channel_record_at(data: bytes, topic: str) -> int:
    return next(p for p, op, ln in _data_records(data)
                if op == 0x04 and topic.encode() in data[p + 9:p + 9 + ln])


def _data_end_at(data: bytes) -> int:
    return next(p for p, op, _ in _data_records(data) if op == 0x0F)


def _without_crc(data: bytes) -> bytes:
    """The same file with the data-end record's CRC 0 ('not set', as older writers leave it)."""
    out = bytearray(data)
    p = _data_end_at(data)
    out[p + 9:p + 13] = b"\0\0\0\0"
    return bytes(out)


def _read(data: bytes, name: str):
    f = _DIR / name
    f.write_bytes(data)
    try:
        return read_bag(f)
    finally:
        f.unlink(missing_ok=True)


def _refused(data: bytes, name: str) -> str:
    with pytest.raises(BagError) as info:
        _read(data, name)
    msg = str(info.value)
    assert msg and "\n" not in msg
    return msg


@pytest.mark.parametrize("comp", sorted(BAGS))
@pytest.mark.parametrize("variant", ["crc", "no-crc", "cut-before-data-end"])
def test_topic_renamed_onto_another_by_one_bit_flip_is_refused(comp, variant):
    """The draw that found the merge: one bit of channel 3's topic turns /p/c into /p/b.

    The reader used to return /p/b with the messages of both channels (wrong numbers); now the
    second channel of /p/b is refused at its record, whether or not the file has a data CRC
    and whether or not the recorder got as far as the data-end record.
    """
    data = bytearray(BAGS[comp])
    pos = _channel_record_at(data, "/p/c")
    i = data.index(b"/p/c", pos)
    data[i + 3] ^= 0x01  # 'c' (0x63) -> 'b' (0x62)
    assert data[i:i + 4] == b"/p/b"
    data = bytes(data)
    if variant == "no-crc":
        data = _without_crc(data)
    elif variant == "cut-before-data-end":
        data = data[:_data_end_at(data)]
    msg = _refused(data, f"flip-{comp}-{variant}.mcap")
    assert f"record at byte {pos}" in msg and "channel 3 names topic '/p/b'" in msg, msg
    assert "already channel 2's" in msg, msg


@pytest.mark.parametrize("comp", sorted(BAGS))
def test_topic_renamed_to_a_new_name_fails_the_data_crc_or_keeps_each_channel_apart(comp):
    """/p/c -> /p/k (bit 3): the data-end CRC refuses the file; with no CRC each channel is
    read apart, under the name the file gives it, with its own values."""
    data = bytearray(BAGS[comp])
    i = data.index(b"/p/c", _channel_record_at(data, "/p/c"))
    data[i + 3] ^= 0x08
    assert data[i:i + 4] == b"/p/k"
    msg = _refused(bytes(data), f"k-{comp}.mcap")
    assert "data section CRC mismatch" in msg and f"byte {_data_end_at(data)}" in msg, msg
    out = _read(_without_crc(bytes(data)), f"k-nocrc-{comp}.mcap")
    assert "/p/c" not in out.float64
    assert np.array_equal(out.float64["/p/k"], VALUES["/p/c"])
    assert np.array_equal(out.float64["/p/a"], VALUES["/p/a"])
    assert np.array_equal(out.float64["/p/b"], VALUES["/p/b"])


def _insert_before_first_chunk(data: bytes, record: bytes) -> bytes:
    p = next(p for p, op, _ in _data_records(data) if op == 0x06)
    return _without_crc(data[:p] + record + data[p:])


def _channel(cid: int, topic: str, schema_id: int = 1) -> bytes:
    return record_bytes(Channel(id=cid, schema_id=schema_id, topic=topic,
                                message_encoding="cdr", metadata={}))


def test_a_channel_id_redefined_with_another_topic_is_refused():
    data = _insert_before_first_chunk(BAGS["none"], _channel(2, "/p/x"))
    msg = _refused(data, "cid.mcap")
    assert "channel 2 redefined (topic '/p/b' before, '/p/x' now)" in msg, msg


def test_a_second_channel_of_a_topic_is_refused():
    data = _insert_before_first_chunk(BAGS["zstd"], _channel(9, "/p/a"))
    msg = _refused(data, "dup.mcap")
    assert "channel 9 names topic '/p/a', already channel 1's" in msg, msg


def test_a_channel_record_repeated_as_it_was_reads_the_same_numbers():
    data = BAGS["none"]
    p = _channel_record_at(data, "/p/b")
    ln = _REC.unpack_from(data, p)[1]
    out = _read(_insert_before_first_chunk(data, data[p:p + 9 + ln]), "again.mcap")
    assert all(np.array_equal(out.float64[t], VALUES[t]) for t in TOPICS)


def test_a_schema_id_redefined_is_refused():
    sch = record_bytes(Schema(id=1, name="std_msgs/msg/UInt64", encoding="ros2msg",
                              data=b"uint64 data"))
    msg = _refused(_insert_before_first_chunk(BAGS["none"], sch), "schema.mcap")
    assert "schema 1 redefined" in msg and "'std_msgs/msg/UInt64' now" in msg, msg


def test_split_bag_files_with_their_own_channel_ids_keep_each_topic_apart(tmp_path):
    """Each file of a split bag declares its channels; the same topic under another id in the
    next file is the same signal (the reader used to take the last file's ids for all)."""
    half = N // 2
    files = []
    for part, order in ((0, TOPICS), (1, TOPICS[::-1])):  # channel ids differ between files
        src = tmp_path / f"src{part}"
        with BagWriter(src, chunk_size=2048, fsync=False) as w:
            for k in range(part * half, (part + 1) * half):
                for t in order:
                    w.write_float64(t, k, float(VALUES[t][k]))
        files.append(src / f"src{part}_0.mcap")
    bag = tmp_path / "split"
    bag.mkdir()
    for part, f in enumerate(files):
        shutil.copy(f, bag / f"split_{part}.mcap")
    out = read_bag(bag)
    for t in TOPICS:
        assert np.array_equal(out.float64[t], VALUES[t]), t
        assert np.array_equal(out.log_time_ns[t], np.arange(N) * 100_000), t


def test_the_writer_sets_the_data_section_crc_as_the_mcap_library_checks_it():
    """The mcap library's own stream reader validates our data-end CRC (and refuses a flip)."""
    from mcap.stream_reader import StreamReader
    import io
    data = BAGS["zstd"]
    p = _data_end_at(data)
    assert struct.unpack_from("<I", data, p + 9)[0] != 0
    assert len(list(StreamReader(io.BytesIO(data), validate_crcs=True).records)) > 0
    bad = bytearray(data)
    bad[bad.index(b"/p/c", _channel_record_at(data, "/p/c")) + 3] ^= 0x08
    with pytest.raises(Exception, match="crc"):
        list(StreamReader(io.BytesIO(bytes(bad)), validate_crcs=True).records)


def test_every_hypothesis_setting_is_derandomized():
    """No random test in CI: every hypothesis setting in the suite derandomizes, stores nothing."""
    from hypothesis import settings as hs
    assert hs.default.derandomize and hs.default.database is None
    for f in sorted(Path(__file__).parent.glob("test_*.py")):
        text = f.read_text()
        for i in [m.start() for m in re.finditer(r"\bsettings\(", text)]:
            call = text[i:text.index(")", i)]
            if "register_profile" in text[max(0, i - 20):i]:
                continue
            assert "derandomize=True" in call and "database=None" in call, (f.name, call)
