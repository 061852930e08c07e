"""rosbag2-compatible MCAP bags: a fast writer for 10 kHz Float64 topics and a fast reader.

A bag is a directory ``<bag>/`` holding ``metadata.yaml`` (rosbag2 metadata version 8, as
``ros2 bag`` of Jazzy writes and reads it) and ``<bag>_0.mcap``: profile ``ros2``, schemas
``ros2msg`` with the full definition text, messages ``cdr``, each channel's metadata with
``offered_qos_profiles`` (the YAML string rosbag2 writes) and ``topic_type_hash`` (RIHS01).
The log time and publish time of the message of sample k are ``k * 100_000`` ns (simulated time).

The writer frames the file with the record classes of the ``mcap`` library (header, schemas,
channels, metadata, summary, footer) but builds chunks itself with numpy: a std_msgs/Float64
message record is a fixed 43 bytes, so a chunk of them is one array operation instead of a
Python object per message (``mcap.writer.Writer.add_message`` costs ~6 us a message, which
would be ~40 s for a 60 s run). Messages inside a chunk are sorted by log time (ties: channel
registration order, then write order), each chunk is followed by its message index records,
and schemas and channels are written in the data section before their first chunk, so a file
cut off by a killed recorder stays readable up to its last complete chunk.

custom_data (str -> str) goes to ``metadata.yaml`` ``custom_data`` and to an MCAP Metadata
record named ``nfodd`` (written at open and again, updated, at close; readers take the last).

The reader (:func:`read_bag`) scans the records linearly (it does not need the summary),
decompresses each chunk and picks the fixed-size Float64/UInt64 records out with numpy views.
"""

from __future__ import annotations

import mmap
import os
import struct
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Dict, Iterable, List, Mapping, Optional, Sequence, Tuple, Union

import numpy as np
import yaml

from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (Channel, ChunkIndex, DataEnd, Footer, Header, Metadata, MetadataIndex,
                          Schema, Statistics, SummaryOffset)

from . import msgdefs

try:  # the mcap library itself needs zstandard for zstd chunks; lz4 is optional
    import zstandard as _zstd
except ImportError:  # pragma: no cover
    _zstd = None
try:
    import lz4.frame as _lz4
except ImportError:  # pragma: no cover
    _lz4 = None

SAMPLE_PERIOD_NS = 100_000  # nfodd_common.constants.SAMPLE_PERIOD_NS (kept local: no import cycle)
MCAP_MAGIC = b"\x89MCAP0\r\n"
METADATA_VERSION = 8  # rosbag2 Jazzy (version 9, with QoS as YAML lists, is Kilted's)
ROS_DISTRO = "jazzy"
LIBRARY = "nfodd_bringup.bag"
NFODD_METADATA_NAME = "nfodd"

# custom_data keys the nfodd tools use (all values are strings).
KEY_SCENARIO = "scenario"                # scenario name, e.g. "tracking"
KEY_SCENARIO_PARAMS = "scenario_params"  # JSON object: the scenario dict given to compute_metrics
KEY_SEED = "seed"
KEY_BACKEND = "backend"                  # "inprocess" | "graph"
KEY_WALL_CLOCK_S = "wall_clock_s"
KEY_REAL_TIME_FACTOR = "real_time_factor"
KEY_TRUE_PLANT_FRD = "true_plant_frd"    # JSON {"freq_hz": [...], "mag": [...], "phase_deg": [...]}


class BagError(Exception):
    """A bag cannot be written or read; ``str(err)`` is a one-line message for the user."""


# --------------------------------------------------------------------------------------------
# QoS profiles (rosbag2 metadata version 8 encoding: policies as integers)

_INF = {"sec": 9223372036, "nsec": 854775807}  # RMW_DURATION_INFINITE
# history: 1 keep_last, 2 keep_all; reliability: 1 reliable, 2 best_effort;
# durability: 1 transient_local, 2 volatile; liveliness: 1 automatic
QOS_PRESETS: Dict[str, dict] = {
    "default": {"history": 1, "depth": 10, "reliability": 1, "durability": 2},
    "sensor_reliable": {"history": 1, "depth": 1000, "reliability": 1, "durability": 2},
    "sensor_data": {"history": 1, "depth": 5, "reliability": 2, "durability": 2},
    "latched": {"history": 1, "depth": 1, "reliability": 1, "durability": 1},
    "clock": {"history": 1, "depth": 1, "reliability": 2, "durability": 2},
}


def qos_yaml(qos: Union[str, Mapping, None]) -> str:
    """The ``offered_qos_profiles`` string rosbag2 (metadata v8) writes for one publisher."""
    if qos is None or qos == "":
        qos = "default"
    if isinstance(qos, str):
        if qos not in QOS_PRESETS:
            raise BagError(f"unknown QoS preset '{qos}' (known: {', '.join(QOS_PRESETS)})")
        p = dict(QOS_PRESETS[qos])
    else:
        p = dict(QOS_PRESETS["default"], **dict(qos))
    lines = [
        f"- history: {int(p['history'])}",
        f"  depth: {int(p['depth'])}",
        f"  reliability: {int(p['reliability'])}",
        f"  durability: {int(p['durability'])}",
    ]
    for key in ("deadline", "lifespan"):
        lines += [f"  {key}:", f"    sec: {_INF['sec']}", f"    nsec: {_INF['nsec']}"]
    lines.append(f"  liveliness: {int(p.get('liveliness', 1))}")
    lines += ["  liveliness_lease_duration:", f"    sec: {_INF['sec']}", f"    nsec: {_INF['nsec']}"]
    lines.append("  avoid_ros_namespace_conventions: false")
    return "\n".join(lines)


# --------------------------------------------------------------------------------------------
# record layouts

# A Message record of a 12-byte CDR payload (Float64 / UInt64): opcode, length, channel id,
# sequence, log time, publish time, encapsulation header, 8-byte value.
FIXED_REC = np.dtype([("op", "u1"), ("len", "<u8"), ("ch", "<u2"), ("seq", "<u4"),
                      ("lt", "<u8"), ("pt", "<u8"), ("enc", "<u4"), ("val", "<f8")])
assert FIXED_REC.itemsize == 43
FIXED_LEN = 34  # record length field of a FIXED_REC
_ENC_LE = struct.unpack("<I", msgdefs.CDR_LE_HEADER)[0]
_IDX_REC = np.dtype([("lt", "<u8"), ("off", "<u8")])
_MSG_HEAD = struct.Struct("<BQHIQQ")  # opcode, length, channel, sequence, log time, publish time
_REC_HEAD = struct.Struct("<BQ")


def _now_ns() -> int:
    return time.time_ns()


def _atomic_write_text(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


@dataclass
class _Topic:
    name: str
    msg_type: str
    channel_id: int
    qos: str
    type_hash: str
    count: int = 0
    first_ns: Optional[int] = None
    last_ns: Optional[int] = None
    seq: int = 0


class BagWriter:
    """Write a rosbag2 bag directory with one MCAP file.

    ``BagWriter(bag_dir, custom_data=..., compression="zstd"|"lz4"|"none", chunk_size=bytes)``.
    Topics of known types (:data:`msgdefs.KNOWN_TYPES`) are registered on their first write; use
    :meth:`add_topic` for a QoS other than the default or a custom type. ``close()`` (idempotent;
    also on leaving a ``with`` block) writes the summary, the footer and the final metadata.yaml.
    """

    def __init__(self, bag_dir: Union[str, os.PathLike], *, custom_data: Optional[Mapping] = None,
                 compression: str = "zstd", chunk_size: int = 1 << 20, compression_level: int = 3,
                 message_index: bool = True, float64_qos: Union[str, Mapping] = "sensor_reliable",
                 metadata_interval_s: float = 2.0, fsync: bool = True):
        self.bag_dir = Path(bag_dir)
        if self.bag_dir.exists() and (not self.bag_dir.is_dir() or any(self.bag_dir.iterdir())):
            raise BagError(f"{self.bag_dir}: exists and is not an empty directory")
        if compression not in ("zstd", "lz4", "none", "", None):
            raise BagError(f"unknown compression '{compression}' (zstd, lz4 or none)")
        self.compression = "" if compression in ("none", "", None) else compression
        if self.compression == "zstd":
            if _zstd is None:
                raise BagError("zstd compression needs the 'zstandard' package")
            self._cctx = _zstd.ZstdCompressor(level=compression_level, write_content_size=True)
        elif self.compression == "lz4" and _lz4 is None:
            raise BagError("lz4 compression needs the 'lz4' package")
        self.bag_dir.mkdir(parents=True, exist_ok=True)
        self.file_name = f"{self.bag_dir.name}_0.mcap"
        self.mcap_path = self.bag_dir / self.file_name
        self.metadata_path = self.bag_dir / "metadata.yaml"
        self._custom = {str(k): str(v) for k, v in (custom_data or {}).items()}
        self._chunk_msgs = max(1, int(chunk_size) // FIXED_REC.itemsize)
        self._chunk_bytes = int(chunk_size)
        self._message_index = message_index
        self._float64_qos = float64_qos
        self._metadata_interval_s = metadata_interval_s
        self._fsync = fsync
        self._topics: Dict[str, _Topic] = {}
        self._schemas: Dict[str, Schema] = {}
        self._channels: Dict[int, Channel] = {}
        self._fbuf: Dict[str, list] = {}       # float topic -> flat [k0, v0, k1, v1, ...]
        self._fblocks: Dict[str, list] = {}    # float topic -> [(k array, v array)]
        self._extras: list = []                # (log_time, channel id, payload, seq)
        self._extra_bytes = 0
        self._pending = 0
        self._chunk_indexes: List[ChunkIndex] = []
        self._metadata_indexes: List[MetadataIndex] = []
        self._metadata_count = 0
        self._msg_count = 0
        self._t_min: Optional[int] = None
        self._t_max: Optional[int] = None
        self._closed = False
        self._last_meta_write = 0.0
        self._f = open(self.mcap_path, "wb")
        self._f.write(MCAP_MAGIC)
        self._write_record(Header(profile="ros2", library=LIBRARY))
        self._write_metadata_record(NFODD_METADATA_NAME, self._custom)
        self._f.flush()
        self._write_metadata_yaml()

    # ---- public API ---------------------------------------------------------------------

    @property
    def custom_data(self) -> Dict[str, str]:
        return dict(self._custom)

    def update_custom_data(self, values: Mapping) -> None:
        """Add or change custom_data entries (written to the bag at close)."""
        self._custom.update({str(k): str(v) for k, v in values.items()})

    def add_topic(self, name: str, msg_type: str, qos: Union[str, Mapping, None] = "default", *,
                  msgdef: Optional[str] = None, type_hash: Optional[str] = None) -> int:
        """Register a topic; returns its channel id. Re-adding the same name+type is a no-op.

        For a type not in :data:`msgdefs.KNOWN_TYPES` pass ``msgdef`` (the full ``ros2msg``
        text); its ``topic_type_hash`` is then ``type_hash`` or, if not given, empty.
        """
        self._check_open()
        t = self._topics.get(name)
        if t is not None:
            if t.msg_type != msg_type:
                raise BagError(f"topic {name} already registered with type {t.msg_type}")
            return t.channel_id
        qos_text = qos_yaml(qos)
        if msg_type not in self._schemas:
            if msgdef is None:
                if msg_type not in msgdefs.MSG_TEXT:
                    raise BagError(f"unknown message type {msg_type}: pass msgdef= to add_topic")
                msgdef = msgdefs.full_definition(msg_type)
            schema = Schema(id=len(self._schemas) + 1, name=msg_type, encoding="ros2msg",
                            data=msgdef.encode("utf-8"))
            self._schemas[msg_type] = schema
            self._write_record(schema)
        if type_hash is None:
            type_hash = msgdefs.type_hash(msg_type) if msg_type in msgdefs.MSG_TEXT else ""
        cid = len(self._channels) + 1
        ch = Channel(id=cid, topic=name, message_encoding="cdr",
                     schema_id=self._schemas[msg_type].id,
                     metadata={"offered_qos_profiles": qos_text, "topic_type_hash": type_hash})
        self._channels[cid] = ch
        self._write_record(ch)
        self._topics[name] = _Topic(name, msg_type, cid, qos_text, type_hash)
        if msg_type == msgdefs.FLOAT64:
            self._fbuf[name] = []
            self._fblocks[name] = []
        self._f.flush()
        self._write_metadata_yaml()
        return cid

    def write_float64(self, topic: str, sample_index: int, value: float) -> None:
        """Hot path: one std_msgs/Float64 message of sample ``sample_index`` (t = k x 100 us)."""
        buf = self._fbuf.get(topic)
        if buf is None:
            buf = self._float_topic(topic)
        buf.append(sample_index)
        buf.append(value)
        self._pending += 1
        if self._pending >= self._chunk_msgs:
            self._flush_chunk()

    def write_float64_block(self, start_sample: int, columns: Mapping[str, Sequence[float]]) -> None:
        """Vectorised: ``columns[topic][i]`` is sample ``start_sample + i`` of each topic.

        Written in chunk-sized slices, interleaved by sample across the topics.
        """
        cols = {t: np.asarray(v, dtype=np.float64).ravel() for t, v in columns.items()}
        if not cols:
            return
        for t in cols:
            if t not in self._fbuf:
                self._float_topic(t)
        n = max(len(v) for v in cols.values())
        step = max(1, self._chunk_msgs // max(1, len(cols)))
        for i in range(0, n, step):
            for t, v in cols.items():
                part = v[i:i + step]
                if part.size:
                    k = np.arange(start_sample + i, start_sample + i + part.size, dtype=np.int64)
                    self._fblocks[t].append((k, part))
                    self._pending += part.size
            if self._pending >= self._chunk_msgs:
                self._flush_chunk()

    def write_cdr(self, topic: str, log_time_ns: int, data: bytes) -> None:
        """One message of an already registered topic, serialized CDR bytes as given."""
        t = self._topics.get(topic)
        if t is None:
            self._check_open()
            raise BagError(f"topic {topic} is not registered: call add_topic first")
        self._add_extra(t, int(log_time_ns), bytes(data))

    def write_filter_weights(self, topic: str, sample_index: int, weights: Sequence[float]) -> None:
        """One nfodd_interfaces/FilterWeights snapshot, stamped with sample_index's time."""
        t = self._topics.get(topic)
        if t is None:
            self.add_topic(topic, msgdefs.FILTER_WEIGHTS, "default")
            t = self._topics[topic]
        ts = int(sample_index) * SAMPLE_PERIOD_NS
        self._add_extra(t, ts, msgdefs.encode_filter_weights(sample_index, weights, ts))

    def write_uint64(self, topic: str, log_time_ns: int, value: int) -> None:
        """One std_msgs/UInt64 message (e.g. the recorder's flow credit)."""
        t = self._topics.get(topic)
        if t is None:
            self.add_topic(topic, msgdefs.UINT64, "default")
            t = self._topics[topic]
        self._add_extra(t, int(log_time_ns), msgdefs.encode_uint64(value))

    def write_clock(self, log_time_ns: int, topic: str = "/clock") -> None:
        """One rosgraph_msgs/Clock message carrying ``log_time_ns``."""
        t = self._topics.get(topic)
        if t is None:
            self.add_topic(topic, msgdefs.CLOCK, "clock")
            t = self._topics[topic]
        self._add_extra(t, int(log_time_ns), msgdefs.encode_clock(log_time_ns))

    def flush(self) -> None:
        """Write the buffered messages as a chunk and flush the file (not a summary)."""
        self._check_open()
        self._flush_chunk()
        self._f.flush()

    def close(self) -> None:
        """Finish the MCAP file (summary, footer) and write metadata.yaml. Idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            self._flush_chunk()
            self._write_metadata_record(NFODD_METADATA_NAME, self._custom)
            self._write_metadata_record(
                "rosbag2", {"serialized_metadata": yaml.safe_dump(
                    self._metadata_dict()["rosbag2_bagfile_information"], sort_keys=False)})
            self._write_record(DataEnd(data_section_crc=0))
            self._write_summary()
            self._f.flush()
            if self._fsync:
                os.fsync(self._f.fileno())
        finally:
            self._fbuf = {}  # later write_float64 calls take the slow path and raise
            try:
                self._f.close()
            finally:
                self._write_metadata_yaml(force=True)

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):  # a writer dropped without close() still leaves a complete file
        try:
            if not self._closed and hasattr(self, "_f"):
                self.close()
        except Exception:
            pass

    @property
    def message_count(self) -> int:
        return self._msg_count + self._pending

    # ---- internals ----------------------------------------------------------------------

    def _check_open(self) -> None:
        if self._closed:
            raise BagError(f"{self.bag_dir}: bag writer is closed")

    def _float_topic(self, topic: str) -> list:
        self._check_open()
        if topic in self._topics:
            raise BagError(f"topic {topic} has type {self._topics[topic].msg_type}, not Float64")
        self.add_topic(topic, msgdefs.FLOAT64, self._float64_qos)
        return self._fbuf[topic]

    def _add_extra(self, t: _Topic, log_time: int, payload: bytes) -> None:
        self._check_open()
        if log_time < 0:
            raise BagError(f"negative log time {log_time} on {t.name}")
        self._extras.append((log_time, t.channel_id, payload, t.seq & 0xFFFFFFFF))
        t.seq += 1
        self._extra_bytes += 31 + len(payload)
        self._pending += 1
        if self._pending >= self._chunk_msgs or self._extra_bytes >= self._chunk_bytes:
            self._flush_chunk()

    def _write_record(self, rec) -> int:
        b = RecordBuilder()
        rec.write(b)
        data = b.end()
        off = self._f.tell()
        self._f.write(data)
        return off

    def _write_metadata_record(self, name: str, data: Mapping[str, str]) -> None:
        b = RecordBuilder()
        Metadata(name=name, metadata=dict(data)).write(b)
        rec = b.end()
        off = self._f.tell()
        self._f.write(rec)
        self._metadata_indexes.append(MetadataIndex(offset=off, length=len(rec), name=name))
        self._metadata_count += 1

    def _flush_chunk(self) -> None:
        if self._pending == 0:
            return
        # fixed-size Float64 records, all topics, in registration order
        ks, vs, cs = [], [], []
        for name, buf in self._fbuf.items():
            cid = self._topics[name].channel_id
            blocks = self._fblocks[name]
            if buf:
                a = np.array(buf, dtype=np.float64).reshape(-1, 2)
                blocks.append((a[:, 0].astype(np.int64), a[:, 1]))
                buf.clear()
            for k, v in blocks:
                ks.append(k)
                vs.append(v)
                cs.append(np.full(k.size, cid, dtype=np.uint16))
            blocks.clear()
        if ks:
            k = np.concatenate(ks)
            if k.size and k.min() < 0:
                raise BagError("negative sample index")
            lt = k.astype(np.uint64) * np.uint64(SAMPLE_PERIOD_NS)
            v = np.concatenate(vs)
            c = np.concatenate(cs)
            if c.size > 1 and (np.any(np.diff(lt.view(np.int64)) < 0) or len(cs) > 1):
                order = np.argsort(lt, kind="stable")
                lt, v, c, k = lt[order], v[order], c[order], k[order]
            n = lt.size
            rec = np.empty(n, dtype=FIXED_REC)
            rec["op"] = Opcode.MESSAGE
            rec["len"] = FIXED_LEN
            rec["ch"] = c
            rec["seq"] = (k & 0xFFFFFFFF).astype(np.uint32)
            rec["lt"] = lt
            rec["pt"] = lt
            rec["enc"] = _ENC_LE
            rec["val"] = v
        else:
            n = 0
            lt = np.zeros(0, np.uint64)
            c = np.zeros(0, np.uint16)
            rec = np.empty(0, dtype=FIXED_REC)
        extras = sorted(self._extras, key=lambda e: e[0]) if self._extras else []
        self._extras = []
        self._extra_bytes = 0
        size = FIXED_REC.itemsize
        recbytes = rec.tobytes()
        pieces: List[bytes] = []
        # offsets of the fixed records, shifted by the extra records inserted before them
        shift = np.zeros(n, dtype=np.uint64)
        ex_lt, ex_off, ex_ch = [], [], []
        prev = 0
        inserted = 0
        if extras:
            pos = np.searchsorted(lt, np.array([e[0] for e in extras], dtype=np.uint64),
                                  side="right")
            for (elt, ecid, payload, seq), p in zip(extras, pos):
                p = int(p)
                if p > prev:
                    pieces.append(recbytes[prev * size:p * size])
                    shift[prev:p] = inserted
                    prev = p
                erec = _MSG_HEAD.pack(Opcode.MESSAGE, 22 + len(payload), ecid, seq, elt, elt)
                ex_off.append(p * size + inserted)
                ex_lt.append(elt)
                ex_ch.append(ecid)
                pieces.append(erec)
                pieces.append(payload)
                inserted += len(erec) + len(payload)
        if prev < n:
            pieces.append(recbytes[prev * size:])
            shift[prev:] = inserted
        data = b"".join(pieces) if len(pieces) != 1 else pieces[0]
        offsets = np.arange(n, dtype=np.uint64) * np.uint64(size) + shift

        # per-topic bookkeeping
        all_lt = np.concatenate([lt, np.array(ex_lt, dtype=np.uint64)])
        all_ch = np.concatenate([c, np.array(ex_ch, dtype=np.uint16)])
        all_off = np.concatenate([offsets, np.array(ex_off, dtype=np.uint64)])
        t_start, t_end = int(all_lt.min()), int(all_lt.max())
        by_cid = {t.channel_id: t for t in self._topics.values()}
        index_records: List[Tuple[int, bytes]] = []
        for cid in np.unique(all_ch):
            sel = all_ch == cid
            t = by_cid[int(cid)]
            clt = all_lt[sel]
            t.count += int(clt.size)
            lo, hi = int(clt.min()), int(clt.max())
            t.first_ns = lo if t.first_ns is None else min(t.first_ns, lo)
            t.last_ns = hi if t.last_ns is None else max(t.last_ns, hi)
            if self._message_index:
                idx = np.empty(clt.size, dtype=_IDX_REC)
                coff = all_off[sel]
                o = np.argsort(coff, kind="stable")
                idx["lt"] = clt[o]
                idx["off"] = coff[o]
                body = idx.tobytes()
                head = struct.pack("<BQHI", Opcode.MESSAGE_INDEX, 6 + len(body), int(cid), len(body))
                index_records.append((int(cid), head + body))
        count = int(all_lt.size)
        self._msg_count += count
        self._pending = 0
        self._t_min = t_start if self._t_min is None else min(self._t_min, t_start)
        self._t_max = t_end if self._t_max is None else max(self._t_max, t_end)

        if self.compression == "zstd":
            comp = self._cctx.compress(data)
        elif self.compression == "lz4":
            comp = _lz4.compress(data)
        else:
            comp = data
        crc = zlib.crc32(data)
        cname = self.compression.encode()
        body_len = 8 + 8 + 8 + 4 + 4 + len(cname) + 8 + len(comp)
        head = struct.pack("<BQQQQI", Opcode.CHUNK, body_len, t_start, t_end, len(data), crc)
        head += struct.pack("<I", len(cname)) + cname + struct.pack("<Q", len(comp))
        chunk_off = self._f.tell()
        self._f.write(head)
        self._f.write(comp)
        chunk_len = len(head) + len(comp)
        mi_start = self._f.tell()
        mi_offsets = {}
        pos = mi_start
        for cid, recb in index_records:
            mi_offsets[cid] = pos
            self._f.write(recb)
            pos += len(recb)
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=t_start, message_end_time=t_end, chunk_start_offset=chunk_off,
            chunk_length=chunk_len, message_index_offsets=mi_offsets,
            message_index_length=pos - mi_start, compression=self.compression,
            compressed_size=len(comp), uncompressed_size=len(data)))
        now = time.monotonic()
        if now - self._last_meta_write >= self._metadata_interval_s:
            self._f.flush()
            self._write_metadata_yaml()

    def _write_summary(self) -> None:
        summary_start = self._f.tell()
        sb = RecordBuilder()
        offsets = []

        def group(opcode, records):
            start = sb.count
            for r in records:
                r.write(sb)
            if sb.count > start:
                offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + start,
                                             group_length=sb.count - start))

        group(Opcode.SCHEMA, self._schemas.values())
        group(Opcode.CHANNEL, self._channels.values())
        stats = Statistics(
            message_count=self._msg_count, schema_count=len(self._schemas),
            channel_count=len(self._channels), attachment_count=0,
            metadata_count=self._metadata_count, chunk_count=len(self._chunk_indexes),
            message_start_time=self._t_min or 0, message_end_time=self._t_max or 0,
            channel_message_counts={t.channel_id: t.count for t in self._topics.values()})
        group(Opcode.STATISTICS, [stats])
        group(Opcode.CHUNK_INDEX, self._chunk_indexes)
        group(Opcode.METADATA_INDEX, self._metadata_indexes)
        summary_offset_start = summary_start + sb.count
        for o in offsets:
            o.write(sb)
        summary = sb.end()
        crc = zlib.crc32(summary)
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start,
                                     summary_offset_start), crc)
        self._f.write(summary)
        self._write_record(Footer(summary_start=summary_start,
                                  summary_offset_start=summary_offset_start, summary_crc=crc))
        self._f.write(MCAP_MAGIC)

    def _metadata_dict(self) -> dict:
        start = self._t_min or 0
        duration = max(0, (self._t_max or 0) - start)
        topics = []
        for t in self._topics.values():
            topics.append({
                "topic_metadata": {
                    "name": t.name,
                    "type": t.msg_type,
                    "serialization_format": "cdr",
                    "offered_qos_profiles": t.qos,
                    "type_description_hash": t.type_hash,
                },
                "message_count": t.count,
            })
        return {"rosbag2_bagfile_information": {
            "version": METADATA_VERSION,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": self._msg_count,
            "topics_with_message_count": topics,
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [self.file_name],
            "files": [{
                "path": self.file_name,
                "starting_time": {"nanoseconds_since_epoch": start},
                "duration": {"nanoseconds": duration},
                "message_count": self._msg_count,
            }],
            "custom_data": dict(self._custom),
            "ros_distro": ROS_DISTRO,
        }}

    def _write_metadata_yaml(self, force: bool = False) -> None:
        self._last_meta_write = time.monotonic()
        text = yaml.safe_dump(self._metadata_dict(), sort_keys=False, default_flow_style=False,
                              width=1 << 20)
        if self._fsync or force:
            _atomic_write_text(self.metadata_path, text)
        else:
            tmp = self.metadata_path.with_name("metadata.yaml.tmp")
            tmp.write_text(text, encoding="utf-8")
            os.replace(tmp, self.metadata_path)


# --------------------------------------------------------------------------------------------
# reading

@dataclass
class BagData:
    """What :func:`read_bag` found. Arrays are in log-time (= sample) order."""

    path: str = ""
    float64: Dict[str, np.ndarray] = field(default_factory=dict)
    log_time_ns: Dict[str, np.ndarray] = field(default_factory=dict)
    weights: Dict[str, Tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    uint64: Dict[str, np.ndarray] = field(default_factory=dict)
    other: Dict[str, List[Tuple[int, bytes]]] = field(default_factory=dict)
    custom_data: Dict[str, str] = field(default_factory=dict)
    truncated: bool = False
    warnings: List[str] = field(default_factory=list)
    topics: Dict[str, str] = field(default_factory=dict)
    message_counts: Dict[str, int] = field(default_factory=dict)
    missing_topics: List[str] = field(default_factory=list)
    metadata: Optional[dict] = None
    files: List[str] = field(default_factory=list)
    file_size: int = 0
    chunks: int = 0
    start_time_ns: Optional[int] = None
    end_time_ns: Optional[int] = None
    profile: str = ""
    library: str = ""

    @property
    def duration_s(self) -> float:
        if self.start_time_ns is None or self.end_time_ns is None:
            return 0.0
        return (self.end_time_ns - self.start_time_ns) * 1e-9


def _resolve(path: Union[str, os.PathLike]) -> Tuple[List[Path], Optional[dict], List[str]]:
    p = Path(path)
    warnings: List[str] = []
    if not p.exists():
        raise BagError(f"{p}: no such bag (file or directory not found)")
    meta = None
    if p.is_dir():
        mpath = p / "metadata.yaml"
        files: List[Path] = []
        if mpath.exists():
            try:
                meta = yaml.safe_load(mpath.read_text(encoding="utf-8"))
                info = meta["rosbag2_bagfile_information"]
            except Exception as e:  # noqa: BLE001
                warnings.append(f"{mpath}: unreadable metadata.yaml ({type(e).__name__}); "
                                f"looking for .mcap files instead")
                meta = None
            else:
                sid = str(info.get("storage_identifier", ""))
                if sid and sid != "mcap":
                    raise BagError(f"{p}: a '{sid}' bag; only MCAP bags are supported "
                                   f"(convert it with 'ros2 bag convert')")
                for rel in info.get("relative_file_paths") or []:
                    fp = p / rel
                    if fp.exists():
                        files.append(fp)
                    else:
                        warnings.append(f"{p}: file {rel} listed in metadata.yaml is missing")
        if not files:
            files = sorted(x for x in p.glob("*.mcap") if x.is_file())
        if not files:
            raise BagError(f"{p}: not a bag (no metadata.yaml with MCAP files and no .mcap file)")
        return files, meta, warnings
    mpath = p.parent / "metadata.yaml"
    if mpath.exists():
        try:
            m = yaml.safe_load(mpath.read_text(encoding="utf-8"))
            if p.name in (m["rosbag2_bagfile_information"].get("relative_file_paths") or []):
                meta = m
        except Exception:  # noqa: BLE001
            pass
    return [p], meta, warnings


class _FileReader:
    """Linear scan of one MCAP file."""

    def __init__(self, path: Path, want, progress, out: BagData, state: dict):
        self.path = path
        self.want = want
        self.progress = progress
        self.out = out
        self.s = state  # shared across files: schemas, channels, accumulators

    def run(self) -> None:
        path = self.path
        size = path.stat().st_size
        self.out.file_size += size
        if size == 0:
            raise BagError(f"{path}: empty file (0 bytes): nothing was recorded")
        with open(path, "rb") as f:
            if size < len(MCAP_MAGIC) or f.read(8) != MCAP_MAGIC:
                raise BagError(f"{path}: not an MCAP file")
            mm = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
        try:
            self._scan(memoryview(mm), size)
        finally:
            try:
                mm.close()
            except BufferError:  # a numpy view still refers to it; freed with it
                pass

    def _scan(self, mv: memoryview, size: int) -> None:
        path = self.path
        pos = 8
        first = True
        ended = False
        chunks = 0
        problem = None
        last_report = 0
        while pos < size:
            if pos + 9 > size:
                problem = f"file ends inside a record header at byte {pos}"
                break
            op, ln = _REC_HEAD.unpack_from(mv, pos)
            end = pos + 9 + ln
            if first and (op != Opcode.HEADER or end > size):
                raise BagError(f"{path}: corrupt MCAP file (no valid header record)")
            if end > size:
                problem = (f"record at byte {pos} (opcode 0x{op:02x}, {ln} bytes) "
                           f"runs past the end of the file")
                break
            if first:
                try:
                    plen = struct.unpack_from("<I", mv, pos + 9)[0]
                    self.out.profile = bytes(mv[pos + 13:pos + 13 + plen]).decode()
                    llen = struct.unpack_from("<I", mv, pos + 13 + plen)[0]
                    self.out.library = bytes(mv[pos + 17 + plen:pos + 17 + plen + llen]).decode()
                except Exception as e:  # noqa: BLE001
                    raise BagError(f"{path}: corrupt MCAP header ({e})") from None
                first = False
            elif op == Opcode.CHUNK:
                try:
                    self._chunk(mv, pos + 9, end)
                except BagError:
                    raise
                except Exception as e:  # noqa: BLE001
                    if chunks == 0 and not self.s["any_chunk"]:
                        raise BagError(f"{path}: corrupt MCAP data in the first chunk at byte "
                                       f"{pos} ({type(e).__name__}: {e})") from None
                    problem = f"corrupt chunk at byte {pos} ({type(e).__name__}: {e})"
                    break
                chunks += 1
                self.s["any_chunk"] = True
            elif op == Opcode.SCHEMA:
                self._schema(mv[pos + 9:end])
            elif op == Opcode.CHANNEL:
                self._channel(mv[pos + 9:end])
            elif op == Opcode.MESSAGE:
                self._message(mv, pos, end)
            elif op == Opcode.METADATA:
                self._metadata(mv[pos + 9:end])
            elif op == Opcode.DATA_END:
                ended = True
                break
            elif op == Opcode.FOOTER:
                ended = True
                break
            elif op == 0 or op > 0x0F and op < 0x80:
                problem = f"invalid record opcode 0x{op:02x} at byte {pos}"
                if chunks == 0 and not self.s["any_chunk"]:
                    raise BagError(f"{path}: corrupt MCAP file ({problem})")
                break
            pos = end
            if self.progress is not None and pos - last_report > (1 << 22):
                last_report = pos
                self._report(pos, size)
        self.out.chunks += chunks
        if not ended:
            self.out.truncated = True
            t_end = self.s["t_max"]
            upto = f"data up to t = {t_end * 1e-9:.4f} s" if t_end is not None else "no messages"
            why = problem or "the file ends without a data-end record and summary"
            self.out.warnings.append(
                f"{path.name}: truncated MCAP file ({why}; the recorder was probably killed): "
                f"read {chunks} complete chunk(s), {upto}")
        self._report(size, size)

    def _report(self, pos: int, size: int) -> None:
        if self.progress is not None:
            done = self.s["bytes_done"] + pos
            try:
                self.progress(min(1.0, done / max(1, self.s["bytes_total"])))
            except Exception:  # noqa: BLE001 - a broken progress callback must not stop a read
                self.progress = None

    # ---- record parsers ----

    def _schema(self, body: memoryview) -> None:
        sid, nlen = struct.unpack_from("<HI", body, 0)
        name = bytes(body[6:6 + nlen]).decode()
        p = 6 + nlen
        (elen,) = struct.unpack_from("<I", body, p)
        enc = bytes(body[p + 4:p + 4 + elen]).decode()
        self.s["schemas"][sid] = (name, enc)

    def _channel(self, body: memoryview) -> None:
        cid, sid, tlen = struct.unpack_from("<HHI", body, 0)
        topic = bytes(body[8:8 + tlen]).decode()
        p = 8 + tlen
        (elen,) = struct.unpack_from("<I", body, p)
        enc = bytes(body[p + 4:p + 4 + elen]).decode()
        name = self.s["schemas"].get(sid, ("", ""))[0]
        self.s["channels"][cid] = (topic, name, enc)
        self.out.topics.setdefault(topic, name)

    def _metadata(self, body: memoryview) -> None:
        (nlen,) = struct.unpack_from("<I", body, 0)
        name = bytes(body[4:4 + nlen]).decode()
        p = 4 + nlen
        (mlen,) = struct.unpack_from("<I", body, p)
        p += 4
        end = p + mlen
        d = {}
        while p < end:
            (kl,) = struct.unpack_from("<I", body, p)
            k = bytes(body[p + 4:p + 4 + kl]).decode()
            p += 4 + kl
            (vl,) = struct.unpack_from("<I", body, p)
            v = bytes(body[p + 4:p + 4 + vl]).decode()
            p += 4 + vl
            d[k] = v
        if name == NFODD_METADATA_NAME:
            self.s["nfodd_meta"] = d

    def _message(self, mv, pos: int, end: int) -> None:
        _, ln, cid, seq, lt, pt = _MSG_HEAD.unpack_from(mv, pos)
        self._note_time(lt, lt)
        ch = self.s["channels"].get(cid)
        if ch is None or (self.want is not None and ch[0] not in self.want):
            if ch is not None:
                self.s["counts"][ch[0]] = self.s["counts"].get(ch[0], 0) + 1
            return
        self.s["counts"][ch[0]] = self.s["counts"].get(ch[0], 0) + 1
        self.s["var"].setdefault(cid, []).append((lt, bytes(mv[pos + 31:end])))

    def _note_time(self, lo: int, hi: int) -> None:
        s = self.s
        s["t_min"] = lo if s["t_min"] is None else min(s["t_min"], lo)
        s["t_max"] = hi if s["t_max"] is None else max(s["t_max"], hi)

    def _chunk(self, mv: memoryview, p: int, end: int) -> None:
        t0, t1, usize, crc, clen = struct.unpack_from("<QQQII", mv, p)
        comp = bytes(mv[p + 32:p + 32 + clen]).decode()
        q = p + 32 + clen
        (rlen,) = struct.unpack_from("<Q", mv, q)
        q += 8
        if q + rlen > end:
            raise ValueError("chunk records run past the chunk record")
        raw = mv[q:q + rlen]
        if comp == "":
            data = bytes(raw)
        elif comp == "zstd":
            if _zstd is None:
                raise BagError("this bag uses zstd compression: install the 'zstandard' package")
            data = _zstd.ZstdDecompressor().decompress(raw, max_output_size=usize)
        elif comp == "lz4":
            if _lz4 is None:
                raise BagError("this bag uses lz4 compression: install the 'lz4' package")
            data = _lz4.decompress(bytes(raw))
        else:
            raise BagError(f"{self.path}: unsupported chunk compression '{comp}'")
        if len(data) != usize:
            raise ValueError(f"chunk decompressed to {len(data)} bytes, expected {usize}")
        if crc and zlib.crc32(data) != crc:
            raise ValueError("chunk CRC mismatch")
        self._parse_records(data)

    def _parse_records(self, data: bytes) -> None:
        n = len(data)
        size = FIXED_REC.itemsize
        fixed_parts = []
        pos = 0
        chans = self.s["channels"]
        want = self.want
        while pos < n:
            # fast path: a run of consecutive 43-byte message records
            if n - pos >= size and data[pos] == Opcode.MESSAGE and \
                    struct.unpack_from("<Q", data, pos + 1)[0] == FIXED_LEN:
                avail = (n - pos) // size
                w = min(avail, 512)
                taken = 0
                while True:
                    view = np.frombuffer(data, dtype=FIXED_REC, count=w - taken,
                                         offset=pos + taken * size)
                    ok = (view["op"] == Opcode.MESSAGE) & (view["len"] == FIXED_LEN)
                    if ok.all():
                        taken = w
                        if w == avail:
                            break
                        w = min(avail, w * 4)
                        continue
                    taken += int(np.argmin(ok))
                    break
                fixed_parts.append(np.frombuffer(data, dtype=FIXED_REC, count=taken, offset=pos))
                pos += taken * size
                continue
            if pos + 9 > n:
                raise ValueError("chunk ends inside a record header")
            op, ln = _REC_HEAD.unpack_from(data, pos)
            end = pos + 9 + ln
            if end > n:
                raise ValueError("record runs past the end of its chunk")
            if op == Opcode.MESSAGE:
                self._message(memoryview(data), pos, end)
            elif op == Opcode.SCHEMA:
                self._schema(memoryview(data)[pos + 9:end])
            elif op == Opcode.CHANNEL:
                self._channel(memoryview(data)[pos + 9:end])
            pos = end
        if not fixed_parts:
            return
        fx = fixed_parts[0] if len(fixed_parts) == 1 else np.concatenate(fixed_parts)
        ch = fx["ch"]
        lts = fx["lt"]
        self._note_time(int(lts.min()), int(lts.max()))
        for cid in np.unique(ch):
            cid = int(cid)
            info = chans.get(cid)
            if info is None:
                continue
            sel = ch == cid
            topic = info[0]
            self.s["counts"][topic] = self.s["counts"].get(topic, 0) + int(np.count_nonzero(sel))
            if want is not None and topic not in want:
                continue
            self.s["fixed"].setdefault(cid, []).append((lts[sel], fx["enc"][sel], fx["val"][sel]))


def read_bag(bag: Union[str, os.PathLike], topics: Optional[Iterable[str]] = None,
             progress: Optional[Callable[[float], None]] = None,
             require_topics: Optional[Iterable[str]] = None) -> BagData:
    """Read a bag directory (or one ``.mcap`` file) into numpy arrays.

    ``topics``: decode only these (None: all). ``progress(fraction)`` is called as file bytes
    are consumed. ``require_topics``: raise :class:`BagError` if any of them is absent.
    Raises :class:`BagError` for a missing, empty, non-MCAP or unreadable bag. A truncated file
    is read up to its last complete chunk, with ``truncated`` set and a warning.
    """
    files, meta, warnings = _resolve(bag)
    out = BagData(path=str(bag), warnings=list(warnings), metadata=meta,
                  files=[str(f) for f in files])
    want = set(topics) if topics is not None else None
    state = {"schemas": {}, "channels": {}, "fixed": {}, "var": {}, "counts": {},
             "t_min": None, "t_max": None, "nfodd_meta": None, "any_chunk": False,
             "bytes_done": 0, "bytes_total": sum(f.stat().st_size for f in files)}
    for fpath in files:
        _FileReader(fpath, want, progress, out, state).run()
        state["bytes_done"] += fpath.stat().st_size

    if meta is not None:
        cd = (meta.get("rosbag2_bagfile_information") or {}).get("custom_data") or {}
        out.custom_data.update({str(k): str(v) for k, v in cd.items()})
    if state["nfodd_meta"]:
        out.custom_data.update(state["nfodd_meta"])
    out.start_time_ns, out.end_time_ns = state["t_min"], state["t_max"]
    out.message_counts = dict(state["counts"])
    for t in out.topics:
        out.message_counts.setdefault(t, 0)

    for cid, (topic, typ, enc) in state["channels"].items():
        if want is not None and topic not in want:
            continue
        parts = state["fixed"].get(cid, [])
        var = state["var"].get(cid, [])
        if parts and typ not in (msgdefs.FLOAT64, msgdefs.UINT64):
            # other 12-byte messages (e.g. Clock, Time) took the fixed-record path: back to bytes
            for lt_a, enc_a, val_a in parts:
                raw = np.empty(lt_a.size, dtype=[("enc", "<u4"), ("val", "<f8")])
                raw["enc"], raw["val"] = enc_a, val_a
                b = raw.tobytes()
                var = var + [(int(lt), b[12 * i:12 * i + 12]) for i, lt in enumerate(lt_a)]
            var.sort(key=lambda x: x[0])
            parts = []
        if typ in (msgdefs.FLOAT64, msgdefs.UINT64):
            lt_list, val_list = [], []
            for lt_a, enc_a, val_a in parts:
                lt_list.append(lt_a)
                v = val_a.view("<u8") if typ == msgdefs.UINT64 else val_a
                be = enc_a != _ENC_LE
                if be.any():
                    v = v.copy()
                    v[be] = v[be].byteswap()
                val_list.append(v)
            if var:
                dec = msgdefs.decode_float64 if typ == msgdefs.FLOAT64 else msgdefs.decode_uint64
                bad = 0
                vl, vv = [], []
                for lt, payload in var:
                    try:
                        vv.append(dec(payload))
                        vl.append(lt)
                    except Exception:  # noqa: BLE001
                        bad += 1
                if bad:
                    out.warnings.append(f"{topic}: {bad} undecodable message(s) skipped")
                lt_list.append(np.array(vl, dtype=np.uint64))
                val_list.append(np.array(vv, dtype=np.float64 if typ == msgdefs.FLOAT64
                                         else np.uint64))
            lt_all = np.concatenate(lt_list) if lt_list else np.zeros(0, np.uint64)
            v_all = np.concatenate(val_list) if val_list else np.zeros(
                0, np.float64 if typ == msgdefs.FLOAT64 else np.uint64)
            if lt_all.size > 1 and np.any(np.diff(lt_all.view(np.int64)) < 0):
                o = np.argsort(lt_all, kind="stable")
                lt_all, v_all = lt_all[o], v_all[o]
            lt_all = lt_all.astype(np.int64)
            if typ == msgdefs.FLOAT64:
                out.float64[topic] = v_all.astype(np.float64, copy=False)
            else:
                out.uint64[topic] = v_all
            out.log_time_ns[topic] = lt_all
        elif typ == msgdefs.FILTER_WEIGHTS:
            var = sorted(var, key=lambda x: x[0])
            ks, ws, bad = [], [], 0
            for lt, payload in var:
                try:
                    _, k, _, w = msgdefs.decode_filter_weights(payload)
                except Exception:  # noqa: BLE001
                    bad += 1
                    continue
                ks.append(k)
                ws.append(w)
            if bad:
                out.warnings.append(f"{topic}: {bad} undecodable FilterWeights message(s) skipped")
            width = max((w.size for w in ws), default=0)
            arr = np.full((len(ws), width), np.nan)
            for i, w in enumerate(ws):
                arr[i, :w.size] = w
            if ws and any(w.size != width for w in ws):
                out.warnings.append(f"{topic}: weight vectors of different lengths (NaN-padded)")
            out.weights[topic] = (np.array(ks, dtype=np.int64), arr)
            out.log_time_ns[topic] = np.array([lt for lt, _ in var][:len(ks)], dtype=np.int64) \
                if not bad else np.array([k * SAMPLE_PERIOD_NS for k in ks], dtype=np.int64)
        else:
            out.other[topic] = list(var)
            out.log_time_ns[topic] = np.array([lt for lt, _ in var], dtype=np.int64)

    if want is not None:
        out.missing_topics = sorted(t for t in want if t not in out.topics)
    if require_topics is not None:
        missing = sorted(t for t in require_topics if t not in out.topics)
        if missing:
            raise BagError(f"{bag}: missing topic(s) {', '.join(missing)} "
                           f"(not a bag of this scenario, or recorded by another program?)")
    if not out.topics and not out.truncated:
        out.warnings.append(f"{bag}: the bag contains no topics")
    return out


def bag_summary(data: BagData) -> str:
    """Human-readable multi-line summary of a read bag (topics, counts, duration)."""
    lines = [f"bag: {data.path}", f"files: {', '.join(data.files)} ({data.file_size} bytes, "
             f"{data.chunks} chunks)", f"duration: {data.duration_s:.4f} s"]
    for t, typ in sorted(data.topics.items()):
        lines.append(f"  {t}  [{typ}]  {data.message_counts.get(t, 0)} msgs")
    return "\n".join(lines)
