# Copyright 2026 nfodd maintainers
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

"""
BagWriter: a rosbag2 bag directory with one MCAP file, fast for 10 kHz Float64 topics.

The file is framed with the record classes of the ``mcap`` library (header, schemas, channels,
metadata, chunk, data end, summary, footer; :mod:`.records`), but the chunk contents are built
with numpy (:mod:`.chunks`): a std_msgs/Float64 message record is a fixed 43 bytes, so a chunk of
them is one array operation instead of a Python object per message
(``mcap.writer.Writer.add_message`` costs ~6 us a message, which would be ~40 s for a 60 s
run; ``python benchmarks/bench_bag.py`` measures both). This module holds the writer's state:
the buffers, the topics, the file and its write errors. Messages inside a chunk are sorted by
log time (ties: channel registration order, then write order), each chunk is followed by its
message index records, and schemas and channels are written in the data section before their
first chunk, so a file cut off by a killed recorder stays readable up to its last complete chunk.

A full disk (or any other write error) raises one :class:`BagError` naming the file and the
bytes it holds. The writer keeps :data:`RESERVE_BYTES` of the disk allocated in a hidden file
of the bag directory while it writes; on a write error it cuts the file back to its last
complete chunk, frees the reserve and closes the file there (metadata, summary, footer), so the
file left behind is a complete MCAP file that every reader opens (rosbags, the mcap library,
Foxglove), and metadata.yaml counts exactly the messages it holds. ``close()`` then adds
nothing. :func:`expected_bag_bytes` and :func:`check_room` refuse a run that cannot fit before
it starts.
"""

from __future__ import annotations

import errno
import os
import time
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Mapping, Optional, Sequence, Tuple, Union

import numpy as np
from mcap.records import (Channel, Chunk, ChunkIndex, DataEnd, Header, Metadata, MetadataIndex,
                          Schema, Statistics)
from nfodd_common.cdr import encode_uint64

from . import chunks
from . import metadata as md
from . import msgtypes
from .records import (FIXED_REC, LIBRARY, MCAP_MAGIC, MESSAGE_HEAD_SIZE, NFODD_METADATA_NAME,
                      SAMPLE_PERIOD_NS, BagError, Opcode, lz4, message_index_record,
                      record_bytes, zstd)


#: disk space the writer keeps allocated (a hidden file in the bag directory) to close its file
#: on a full disk: the summary (a chunk index of ~80 + 10 x channels bytes per chunk), the
#: footer and metadata.yaml of any nfodd run fit in it
RESERVE_BYTES = 256 * 1024
RESERVE_NAME = ".nfodd-reserve"
#: bytes per simulated second of an nfodd run's bag: the shipped scenarios write 3.1-3.4 MB
#: per simulated second (docs/faults.md); :func:`expected_bag_bytes` takes 4 MB/s
BAG_BYTES_PER_S = 4_000_000


def expected_bag_bytes(duration_s: float) -> int:
    """Estimate from above the bytes an nfodd run of ``duration_s`` writes (bag + reserve)."""
    return int(BAG_BYTES_PER_S * max(0.0, float(duration_s))) + RESERVE_BYTES + 64 * 1024


def check_room(path: Union[str, os.PathLike], duration_s: float, option: str = "") -> None:
    """Raise OSError (one line) if the file system of ``path`` cannot hold a run's bag."""
    import shutil
    need = expected_bag_bytes(duration_s)
    free = shutil.disk_usage(path).free
    if free < need:
        where = f"{option} {path}" if option else str(path)
        raise OSError(errno.ENOSPC, f"{where}: {free / 1e6:.1f} MB free, a {duration_s:g} s "
                                    f"run's bag needs about {need / 1e6:.1f} MB; free some "
                                    "space or choose another --out")


@dataclass
class _Topic(md.TopicEntry):
    channel_id: int = 0
    first_ns: Optional[int] = None
    last_ns: Optional[int] = None
    seq: int = 0


class BagWriter:
    """
    Write a rosbag2 bag directory with one MCAP file.

    ``BagWriter(bag_dir, custom_data=..., compression="zstd"|"lz4"|"none", chunk_size=bytes)``.
    Topics of installed types (see :func:`.msgtypes.is_known`) are registered on their first
    write; use :meth:`add_topic` for a QoS other than the default or a custom type. ``close()``
    (idempotent; also on leaving a ``with`` block) writes the summary, the footer and the final
    metadata.yaml.
    """

    def __init__(self, bag_dir: Union[str, os.PathLike], *, custom_data: Optional[Mapping] = None,
                 compression: str = "zstd", chunk_size: int = 1 << 20, compression_level: int = 1,
                 message_index: bool = True, float64_qos: Union[str, Mapping] = "sensor_reliable",
                 metadata_interval_s: float = 2.0, fsync: bool = True):
        self.bag_dir = Path(bag_dir)
        if self.bag_dir.exists() and (not self.bag_dir.is_dir() or any(self.bag_dir.iterdir())):
            raise BagError(f"{self.bag_dir}: exists and is not an empty directory")
        if compression not in ("zstd", "lz4", "none", "", None):
            raise BagError(f"unknown compression '{compression}' (zstd, lz4 or none)")
        self.compression = "" if compression in ("none", "", None) else compression
        if self.compression == "zstd":
            if zstd is None:
                raise BagError("zstd compression needs the 'zstandard' package")
            self._cctx = zstd.ZstdCompressor(level=compression_level, write_content_size=True)
        elif self.compression == "lz4" and lz4 is None:
            raise BagError("lz4 compression needs the 'lz4' package")
        self.bag_dir.mkdir(parents=True, exist_ok=True)
        self.file_name = f"{self.bag_dir.name}_0.mcap"
        self.mcap_path = self.bag_dir / self.file_name
        self.metadata_path = self.bag_dir / md.METADATA_FILE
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
        self._msg_count = 0
        self._t_min: Optional[int] = None
        self._t_max: Optional[int] = None
        self._closed = False
        self._last_meta_write = 0.0
        self._meta_template = md.MetadataTemplate()
        self._meta_version = 0  # changes with the topics and the custom data
        #: the write error that ended the recording (raised again by later writes)
        self._failed: Optional[BagError] = None
        #: file offsets where a complete record (a chunk: with its message indexes) ends
        self._boundaries: List[int] = []
        #: closing the file after a write error: a second error is raised as is
        self._salvaging = False
        # unbuffered: every write reaches the file, so a write error is seen where it happens
        # and the file's size is what was written
        self._f = open(self.mcap_path, "wb", buffering=0)
        #: CRC-32 of the data section (magic to data end), for the data-end record
        self._data_crc: Optional[int] = 0
        #: per complete chunk: (file offset where it ends, {channel id: (count, first, last)})
        self._tally: List[Tuple[int, Dict[int, Tuple[int, int, int]]]] = []
        self._reserve = self.bag_dir / RESERVE_NAME
        try:
            fd = os.open(self._reserve, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
            try:
                os.posix_fallocate(fd, 0, RESERVE_BYTES)
            finally:
                os.close(fd)
        except OSError as exc:
            self._reserve.unlink(missing_ok=True)
            self._f.close()
            self.mcap_path.unlink(missing_ok=True)
            raise BagError(f"{self.bag_dir}: no room to start a bag: "
                           f"{exc.strerror or exc}") from None
        self._write(MCAP_MAGIC)
        self._write_record(Header(profile="ros2", library=LIBRARY))
        self._write_metadata_record(NFODD_METADATA_NAME, self._custom)
        self._write_metadata_yaml()

    # ---- public API ---------------------------------------------------------------------

    @property
    def custom_data(self) -> Dict[str, str]:
        """Return a copy of the custom_data that close() writes."""
        return dict(self._custom)

    def update_custom_data(self, values: Mapping) -> None:
        """Add or change custom_data entries (written to the bag at close)."""
        self._custom.update({str(k): str(v) for k, v in values.items()})
        self._meta_version += 1

    def add_topic(self, name: str, msg_type: str, qos: Union[str, Mapping, None] = "default", *,
                  msgdef: Optional[str] = None, type_hash: Optional[str] = None) -> int:
        """
        Register a topic; returns its channel id. Re-adding the same name+type is a no-op.

        For a type whose ``.msg`` file is not installed pass ``msgdef`` (the full ``ros2msg``
        text); its ``topic_type_hash`` is then ``type_hash`` or, if not given, empty.
        """
        self._check_open()
        t = self._topics.get(name)
        if t is not None:
            if t.msg_type != msg_type:
                raise BagError(f"topic {name} already registered with type {t.msg_type}")
            return t.channel_id
        qos_text = md.qos_yaml(qos)
        known = msgtypes.is_known(msg_type)
        if msg_type not in self._schemas:
            if msgdef is None:
                if not known:
                    raise BagError(f"unknown message type {msg_type}: pass msgdef= to add_topic")
                msgdef = msgtypes.full_definition(msg_type)
            schema = Schema(id=len(self._schemas) + 1, name=msg_type, encoding="ros2msg",
                            data=msgdef.encode("utf-8"))
            self._schemas[msg_type] = schema
            self._write_record(schema)
        if type_hash is None:
            type_hash = msgtypes.type_hash(msg_type) if known else ""
        cid = len(self._channels) + 1
        ch = Channel(id=cid, topic=name, message_encoding="cdr",
                     schema_id=self._schemas[msg_type].id,
                     metadata={"offered_qos_profiles": qos_text, "topic_type_hash": type_hash})
        self._channels[cid] = ch
        self._write_record(ch)
        self._topics[name] = _Topic(name, msg_type, qos_text, type_hash, channel_id=cid)
        if msg_type == msgtypes.FLOAT64:
            self._fbuf[name] = []
            self._fblocks[name] = []
        self._meta_version += 1
        # the channel record is in the file already; metadata.yaml gets it at the next interval
        self._maybe_write_metadata_yaml()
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

    def write_float64_block(self, start_sample: int,
                            columns: Mapping[str, Sequence[float]]) -> None:
        """
        Vectorised: ``columns[topic][i]`` is sample ``start_sample + i`` of each topic.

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

    def write_filter_weights(self, topic: str, sample_index: int,
                             weights: Sequence[float]) -> None:
        """One nfodd_interfaces/FilterWeights snapshot, stamped with sample_index's time."""
        t = self._topic_of_type(topic, msgtypes.FILTER_WEIGHTS, "weights")
        ts = int(sample_index) * SAMPLE_PERIOD_NS
        self._add_extra(t, ts, msgtypes.encode_filter_weights(sample_index, weights, ts))

    def write_event(self, topic: str, msg_type: str, sample_index: int, **fields) -> None:
        """One flat event message (e.g. nfodd_interfaces/Setpoint) logged at sample_index."""
        t = self._topic_of_type(topic, msg_type, "latched_history")
        self._add_extra(t, int(sample_index) * SAMPLE_PERIOD_NS,
                        msgtypes.encode_message(msg_type, sample_index=int(sample_index),
                                                **fields))

    def write_uint64(self, topic: str, log_time_ns: int, value: int) -> None:
        """One std_msgs/UInt64 message (e.g. the recorder's flow credit)."""
        t = self._topic_of_type(topic, msgtypes.UINT64, "default")
        self._add_extra(t, int(log_time_ns), encode_uint64(value))

    def write_clock(self, log_time_ns: int, topic: str = "/clock") -> None:
        """One rosgraph_msgs/Clock message carrying ``log_time_ns``."""
        t = self._topic_of_type(topic, msgtypes.CLOCK, "clock")
        self._add_extra(t, int(log_time_ns), msgtypes.encode_clock(log_time_ns))

    def flush(self) -> None:
        """Write the buffered messages as a chunk and flush the file (not a summary)."""
        self._check_open()
        self._flush_chunk()

    def close(self) -> None:
        """Finish the MCAP file (summary, footer) and write metadata.yaml. Idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            self._flush_chunk()
            self._write_metadata_record(NFODD_METADATA_NAME, self._custom)
            self._write_metadata_record(
                "rosbag2", {"serialized_metadata": md.serialized_metadata(self._information())})
            # not a place to cut: a file ending in data-end would look complete without a summary
            crc, self._data_crc = self._data_crc, None
            self._write(record_bytes(DataEnd(data_section_crc=crc)), complete=False)
            self._write_summary()
            if self._fsync:
                try:
                    os.fsync(self._f.fileno())
                except OSError as exc:
                    self._fail(exc)
        finally:
            self._fbuf = {}  # later write_float64 calls take the slow path and raise
            try:
                self._f.close()
            except OSError:  # unbuffered: nothing is lost here
                pass
            self._write_metadata_yaml(force=True)
            self._reserve.unlink(missing_ok=True)

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):  # a writer dropped without close() still leaves a complete file
        try:
            if not self._closed and hasattr(self, "_f"):
                self.close()
        except Exception:  # noqa: BLE001 - nothing can be reported from a finaliser
            pass

    @property
    def message_count(self) -> int:
        """Count the messages written so far, buffered ones included."""
        return self._msg_count + self._pending

    # ---- internals ----------------------------------------------------------------------

    def _check_open(self) -> None:
        if self._failed is not None:
            raise self._failed
        if self._closed:
            raise BagError(f"{self.bag_dir}: bag writer is closed")

    def _topic_of_type(self, topic: str, msg_type: str, qos: str) -> _Topic:
        t = self._topics.get(topic)
        if t is None:
            self.add_topic(topic, msg_type, qos)
            t = self._topics[topic]
        return t

    def _float_topic(self, topic: str) -> list:
        self._check_open()
        if topic in self._topics:
            raise BagError(f"topic {topic} has type {self._topics[topic].msg_type}, not Float64")
        self.add_topic(topic, msgtypes.FLOAT64, self._float64_qos)
        return self._fbuf[topic]

    def _add_extra(self, t: _Topic, log_time: int, payload: bytes) -> None:
        self._check_open()
        if log_time < 0:
            raise BagError(f"negative log time {log_time} on {t.name}")
        self._extras.append((log_time, t.channel_id, payload, t.seq & 0xFFFFFFFF))
        t.seq += 1
        self._extra_bytes += MESSAGE_HEAD_SIZE + len(payload)
        self._pending += 1
        if self._pending >= self._chunk_msgs or self._extra_bytes >= self._chunk_bytes:
            self._flush_chunk()

    def _tell(self) -> int:
        if self._failed is not None:
            raise self._failed
        return self._f.tell()

    def _write(self, data: bytes, complete: bool = True) -> None:
        """Write all of ``data``; ``complete``: a record (group) ends here."""
        if self._failed is not None:
            raise self._failed
        view = memoryview(data)
        try:
            while view:
                view = view[self._f.write(view):]
        except OSError as exc:
            if self._salvaging:
                raise
            self._fail(exc)
        if self._data_crc is not None:
            self._data_crc = zlib.crc32(data, self._data_crc)
        if complete:
            self._boundaries.append(self._f.tell())

    def _fail(self, exc: OSError):
        """
        Close the file at its last complete chunk and raise one BagError (once).

        The file is cut back to the end of its last complete chunk, the reserve freed, and the
        metadata, summary and footer of the chunks it holds written there (metadata.yaml
        counts them); if even that fails, the file stays cut at that chunk.
        """
        if self._failed is None:
            kept = 0
            try:
                size = os.fstat(self._f.fileno()).st_size
                kept = max([b for b in self._boundaries if b <= size], default=0)
                os.ftruncate(self._f.fileno(), kept)
            except (OSError, ValueError):
                pass
            what = "disk full" if exc.errno == errno.ENOSPC else (exc.strerror or str(exc))
            self._keep_chunks_before(kept)
            self._reserve.unlink(missing_ok=True)
            closed = self._close_at(kept)
            n = len(self._chunk_indexes)
            how = ("closed there, a complete MCAP file" if closed else
                   "cut there (no room even for its summary: readable by nfodd's reader)")
            self._failed = BagError(
                f"{self.mcap_path}: {what} after {kept} bytes written; the bag is kept up to its "
                f"last complete chunk ({n} chunk{'s' if n != 1 else ''}, {self._msg_count} "
                f"messages), {how}")
            self._closed = True
            try:
                self._f.close()
            except OSError:
                pass
            self._write_metadata_yaml(force=True)
        raise self._failed from None

    def _keep_chunks_before(self, kept: int) -> None:
        """Forget the chunks (and their messages) that do not end by offset ``kept``."""
        self._chunk_indexes = [c for c in self._chunk_indexes
                               if c.chunk_start_offset + c.chunk_length <= kept]
        self._tally = [(end, t) for end, t in self._tally if end <= kept]
        self._boundaries = [b for b in self._boundaries if b <= kept]
        self._metadata_indexes = [m for m in self._metadata_indexes
                                  if m.offset + m.length <= kept]
        self._pending, self._extras, self._fbuf = 0, [], {}
        by_cid = {t.channel_id: t for t in self._topics.values()}
        for t in by_cid.values():
            t.count, t.first_ns, t.last_ns = 0, None, None
        for _, chunk in self._tally:
            for cid, (n, lo, hi) in chunk.items():
                t = by_cid[cid]
                t.count += n
                t.first_ns = lo if t.first_ns is None else min(t.first_ns, lo)
                t.last_ns = hi if t.last_ns is None else max(t.last_ns, hi)
        self._msg_count = sum(t.count for t in by_cid.values())
        firsts = [t.first_ns for t in by_cid.values() if t.first_ns is not None]
        lasts = [t.last_ns for t in by_cid.values() if t.last_ns is not None]
        self._t_min = min(firsts) if firsts else None
        self._t_max = max(lasts) if lasts else None

    def _close_at(self, kept: int) -> bool:
        """Write metadata, data end, summary and footer at ``kept``; False if that fails."""
        self._salvaging = True
        try:
            self._f.seek(kept)
            self._write_metadata_record(NFODD_METADATA_NAME, self._custom)
            self._write_metadata_record(
                "rosbag2", {"serialized_metadata": md.serialized_metadata(self._information())})
            self._write(record_bytes(DataEnd(data_section_crc=0)), complete=False)
            self._write_summary()
            if self._fsync:
                os.fsync(self._f.fileno())
            return True
        except (OSError, BagError):
            try:
                os.ftruncate(self._f.fileno(), kept)
            except (OSError, ValueError):
                pass
            return False
        finally:
            self._salvaging = False

    def _write_record(self, rec) -> int:
        data = record_bytes(rec)
        off = self._tell()
        self._write(data)
        return off

    def _write_metadata_record(self, name: str, data: Mapping[str, str]) -> None:
        rec = record_bytes(Metadata(name=name, metadata=dict(data)))
        off = self._tell()
        self._write(rec)
        self._metadata_indexes.append(MetadataIndex(offset=off, length=len(rec), name=name))

    def _float64_blocks(self) -> List[Tuple[np.ndarray, np.ndarray, int]]:
        """Take the buffered Float64 samples: (sample indexes, values, channel id) blocks."""
        blocks = []
        for name, buf in self._fbuf.items():
            cid = self._topics[name].channel_id
            pending = self._fblocks[name]
            if buf:
                a = np.array(buf, dtype=np.float64).reshape(-1, 2)
                pending.append((a[:, 0].astype(np.int64), a[:, 1]))
                buf.clear()
            blocks += [(k, v, cid) for k, v in pending]
            pending.clear()
        return blocks

    def _flush_chunk(self) -> None:
        if self._pending == 0:
            return
        rec, lt, c = chunks.float64_records(self._float64_blocks())
        extras = sorted(self._extras, key=lambda e: e[0]) if self._extras else []
        self._extras = []
        self._extra_bytes = 0
        data, all_lt, all_ch, all_off = chunks.chunk_records(rec, lt, c, extras)

        # per-topic bookkeeping
        t_start, t_end = int(all_lt.min()), int(all_lt.max())
        by_cid = {t.channel_id: t for t in self._topics.values()}
        index_records: List[Tuple[int, bytes]] = []
        tally: Dict[int, Tuple[int, int, int]] = {}
        for cid in np.unique(all_ch):
            sel = all_ch == cid
            t = by_cid[int(cid)]
            clt = all_lt[sel]
            t.count += int(clt.size)
            lo, hi = int(clt.min()), int(clt.max())
            tally[int(cid)] = (int(clt.size), lo, hi)
            t.first_ns = lo if t.first_ns is None else min(t.first_ns, lo)
            t.last_ns = hi if t.last_ns is None else max(t.last_ns, hi)
            if self._message_index:
                coff = all_off[sel]
                o = np.argsort(coff, kind="stable")
                index_records.append((int(cid), message_index_record(int(cid), clt[o], coff[o])))
        self._msg_count += int(all_lt.size)
        self._pending = 0
        self._t_min = t_start if self._t_min is None else min(self._t_min, t_start)
        self._t_max = t_end if self._t_max is None else max(self._t_max, t_end)
        self._write_chunk(data, t_start, t_end, index_records, tally)

    def _write_chunk(self, data: bytes, t_start: int, t_end: int,
                     index_records: List[Tuple[int, bytes]],
                     tally: Optional[Dict[int, Tuple[int, int, int]]] = None) -> None:
        if self.compression == "zstd":
            comp = self._cctx.compress(data)
        elif self.compression == "lz4":
            comp = lz4.compress(data)
        else:
            comp = data
        chunk = record_bytes(Chunk(
            compression=self.compression, data=comp, message_start_time=t_start,
            message_end_time=t_end, uncompressed_crc=zlib.crc32(data),
            uncompressed_size=len(data)))
        chunk_off = self._tell()
        self._write(chunk, complete=not index_records)
        mi_start = self._tell()
        mi_offsets = {}
        pos = mi_start
        for i, (cid, recb) in enumerate(index_records):
            mi_offsets[cid] = pos
            self._write(recb, complete=i == len(index_records) - 1)
            pos += len(recb)
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=t_start, message_end_time=t_end, chunk_start_offset=chunk_off,
            chunk_length=len(chunk), message_index_offsets=mi_offsets,
            message_index_length=pos - mi_start, compression=self.compression,
            compressed_size=len(comp), uncompressed_size=len(data)))
        self._tally.append((self._boundaries[-1], tally or {}))
        self._maybe_write_metadata_yaml()

    def _write_summary(self) -> None:
        stats = Statistics(
            message_count=self._msg_count, schema_count=len(self._schemas),
            channel_count=len(self._channels), attachment_count=0,
            metadata_count=len(self._metadata_indexes), chunk_count=len(self._chunk_indexes),
            message_start_time=self._t_min or 0, message_end_time=self._t_max or 0,
            channel_message_counts={t.channel_id: t.count for t in self._topics.values()})
        summary, footer = chunks.summary_section(self._tell(), [
            (Opcode.SCHEMA, self._schemas.values()),
            (Opcode.CHANNEL, self._channels.values()),
            (Opcode.STATISTICS, [stats]),
            (Opcode.CHUNK_INDEX, self._chunk_indexes),
            (Opcode.METADATA_INDEX, self._metadata_indexes)])
        self._write(summary, complete=False)
        self._write(footer, complete=False)
        self._write(MCAP_MAGIC)

    def _information(self) -> dict:
        return md.bagfile_information(self.file_name, self._topics.values(), self._msg_count,
                                      self._t_min, self._t_max, self._custom)

    def _maybe_write_metadata_yaml(self) -> None:
        """metadata.yaml again if the last one is ``metadata_interval_s`` old (crash safety)."""
        if time.monotonic() - self._last_meta_write >= self._metadata_interval_s:
            self._write_metadata_yaml()

    def _write_metadata_yaml(self, force: bool = False) -> None:
        self._last_meta_write = time.monotonic()
        try:
            text = self._meta_template.text(
                self._meta_version, self.file_name, list(self._topics.values()), self._msg_count,
                self._t_min, self._t_max, self._custom)
            md.write_metadata_yaml(self.metadata_path, text, self._fsync or force)
        except OSError as exc:
            # no stray metadata.yaml.tmp; the previous metadata.yaml (if any) stays
            self.metadata_path.with_name(self.metadata_path.name + ".tmp").unlink(
                missing_ok=True)
            if self._failed is None:
                self._fail(exc)
