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
read_bag: a bag directory (or one ``.mcap`` file) into numpy arrays; bag_summary.

The reader scans the file's records linearly and does not need the summary, which is what makes
a file cut off by a killed recorder readable up to its last complete chunk. The outer loop reads
only opcode and length itself (to say where a file is cut or corrupt, which the ``mcap``
library's ``StreamReader`` cannot); record bodies are parsed with ``mcap.records`` and chunks
decompressed and CRC-checked with ``mcap.stream_reader.get_chunk_data_stream``. Inside a chunk,
runs of fixed-size 43-byte Float64/UInt64 message records are picked out with numpy views
(:data:`.records.FIXED_REC`), the hot path; any other message record is read with one
``struct`` call (:func:`.records.read_message`, measured there).

A damaged file never gives a wrong number. Channels and schemas are kept per file by id, as
the MCAP spec defines them: a record that redefines an id differently, or a second channel that
names a topic another channel of the same file already has, is refused in one line naming the
record (the mcap TypeScript reader also refuses a changed channel id; two channels of one topic
cannot both be returned under one topic name, and merging them would mix two signals). The
data-end record's data-section CRC (when the writer set one, as this project's writer and the
mcap libraries do) is checked as the ``mcap`` library's ``StreamReader`` does, which covers the
schema and channel records outside the chunks; the chunks carry their own CRCs. A split bag's
files each declare their channels; one topic in several files is one signal, in file order.
"""

from __future__ import annotations

import json
import mmap
import os
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from collections.abc import MutableMapping
from typing import Callable, Dict, Iterable, List, Optional, Tuple, Union

import numpy as np
from mcap.records import Channel, Chunk, Header, Metadata, Schema
from mcap.stream_reader import get_chunk_data_stream
from nfodd_common import topics as T
from nfodd_common.cdr import decode_float64, decode_uint64

from . import metadata as md
from . import msgtypes
from .records import (ENC_LE, FIXED_LEN, FIXED_REC, MCAP_MAGIC, NFODD_METADATA_NAME,
                      SAMPLE_PERIOD_NS, BagError, Opcode, lz4, read_message, read_record,
                      zstd)

_REC_HEAD = struct.Struct("<BQ")  # every record: opcode, body length
_LEN_AT = struct.Struct("<Q").unpack_from
_FIXED_TYPES = (msgtypes.FLOAT64, msgtypes.UINT64)
_DECODED_TYPES = _FIXED_TYPES + (msgtypes.FILTER_WEIGHTS,)
#: how much of the mapped file the reader keeps resident (pages behind it are released)
_RELEASE_BYTES = 32 << 20


class LogTimes(MutableMapping):
    """
    ``BagData.log_time_ns``: topic -> int64 log times, with the common case held compactly.

    A per-sample topic whose messages sit one per sample on consecutive samples (both nfodd
    backends write them so) is held as its first log time and count, not as an array of 8
    bytes a message; reading ``log_times[topic]`` builds the array (each time: it is not
    kept). :meth:`run` and :meth:`first` answer without building it.
    """

    def __init__(self):
        self._arrays: Dict[str, np.ndarray] = {}
        self._runs: Dict[str, Tuple[int, int]] = {}

    def set_run(self, topic: str, first_ns: int, count: int) -> None:
        """Topic's log times are ``first_ns + i * SAMPLE_PERIOD_NS`` for i < count."""
        self._arrays.pop(topic, None)
        self._runs[topic] = (int(first_ns), int(count))

    def run(self, topic: str) -> Optional[Tuple[int, int]]:
        """(first log time, count) of a topic held compactly, else None."""
        return self._runs.get(topic)

    def first(self, topic: str) -> Optional[int]:
        """Return the first log time of a topic (None: no messages)."""
        r = self._runs.get(topic)
        if r is not None:
            return r[0] if r[1] else None
        a = self._arrays[topic]
        return int(a[0]) if a.size else None

    def __getitem__(self, topic: str) -> np.ndarray:
        r = self._runs.get(topic)
        if r is not None:
            return r[0] + np.arange(r[1], dtype=np.int64) * SAMPLE_PERIOD_NS
        return self._arrays[topic]

    def __setitem__(self, topic: str, value) -> None:
        self._runs.pop(topic, None)
        self._arrays[topic] = value

    def __delitem__(self, topic: str) -> None:
        if self._runs.pop(topic, None) is None:
            del self._arrays[topic]

    def __iter__(self):
        yield from self._runs
        yield from self._arrays

    def __len__(self) -> int:
        return len(self._runs) + len(self._arrays)

    def __contains__(self, topic) -> bool:
        return topic in self._runs or topic in self._arrays


@dataclass
class BagData:
    """What :func:`read_bag` found. Arrays are in log-time (= sample) order."""

    path: str = ""
    float64: Dict[str, np.ndarray] = field(default_factory=dict)
    log_time_ns: LogTimes = field(default_factory=LogTimes)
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
        """Log time from the first to the last message, in seconds (0 without messages)."""
        if self.start_time_ns is None or self.end_time_ns is None:
            return 0.0
        return (self.end_time_ns - self.start_time_ns) * 1e-9


class _FileReader:
    """Linear scan of one MCAP file."""

    def __init__(self, path: Path, want, progress, out: BagData, state: dict):
        self.path = path
        self.want = want
        self.progress = progress
        self.out = out
        self.s = state  # shared across files: topic types, accumulators
        #: this file's schemas (id: (name, encoding, data)) and channels (id: definition)
        self.schemas: Dict[int, tuple] = {}
        self.channels: Dict[int, tuple] = {}
        #: this file's channel of each topic
        self.topic_cid: Dict[str, int] = {}
        self.chunk_pos: Optional[int] = None  # file byte of the chunk being parsed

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
        self._mm = mm
        self._released = 0
        try:
            self._scan(memoryview(mm), size)
        finally:
            try:
                mm.close()
            except BufferError:  # a numpy view still refers to it; freed with it
                pass

    def _release(self, pos: int, since: Optional[int] = None) -> None:
        """
        Drop the mapped pages before ``pos`` from this process (the file is read once).

        They stay in the page cache (a later access maps them again), so the reader's
        resident memory is bounded by :data:`_RELEASE_BYTES` of the file, not its size.
        ``since``: the pages from there on were mapped again (the data-end CRC reads the
        file a second time).
        """
        upto = pos - pos % mmap.PAGESIZE
        if since is not None:
            self._released = min(self._released, since - since % mmap.PAGESIZE)
        if upto > self._released and hasattr(self._mm, "madvise"):
            try:
                self._mm.madvise(mmap.MADV_DONTNEED, self._released, upto - self._released)
            except (OSError, ValueError, AttributeError):
                return
        self._released = upto

    def _no_chunk_yet(self, chunks: int) -> bool:
        return chunks == 0 and not self.s["any_chunk"]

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
            if op == 0 or 0x0F < op < 0x80:
                problem = f"invalid record opcode 0x{op:02x} at byte {pos}"
                if self._no_chunk_yet(chunks):
                    raise BagError(f"{path}: corrupt MCAP file ({problem})")
                break
            if op in (Opcode.DATA_END, Opcode.FOOTER) and not first:
                if op == Opcode.DATA_END and ln >= 4:
                    self._check_data_crc(mv, pos)
                ended = True
                break
            try:
                if first:
                    header = read_record(Header, mv[pos + 9:end])
                    self.out.profile, self.out.library = header.profile, header.library
                    first = False
                elif op == Opcode.CHUNK:
                    self.chunk_pos = pos
                    self._chunk(mv[pos + 9:end])
                    self.chunk_pos = None
                    chunks += 1
                    self.s["any_chunk"] = True
                else:
                    self._record(op, mv, pos, end)
            except BagError:
                raise
            except Exception as e:  # noqa: BLE001 - whatever a corrupt record makes mcap raise
                what = "header" if first else "chunk" if op == Opcode.CHUNK else "record"
                if first:
                    raise BagError(f"{path}: corrupt MCAP header ({e})") from None
                if self._no_chunk_yet(chunks):
                    where = "the first chunk" if op == Opcode.CHUNK else "a record"
                    raise BagError(f"{path}: corrupt MCAP data in {where} at byte {pos} "
                                   f"({type(e).__name__}: {e})") from None
                problem = f"corrupt {what} at byte {pos} ({type(e).__name__}: {e})"
                break
            pos = end
            if pos - self._released >= _RELEASE_BYTES:
                self._release(pos)
            if self.progress is not None and pos - last_report > (1 << 22):
                last_report = pos
                self._report(pos)
        self.out.chunks += chunks
        if not ended:
            self.out.truncated = True
            t_end = self.s["t_max"]
            upto = f"data up to t = {t_end * 1e-9:.4f} s" if t_end is not None else "no messages"
            why = problem or "the file ends without a data-end record and summary"
            self.out.warnings.append(
                f"{path.name}: truncated MCAP file ({why}; the recorder was probably killed): "
                f"read {chunks} complete chunk(s), {upto}")
        self._report(size)

    def _check_data_crc(self, mv: memoryview, pos: int) -> None:
        """Check the data-end record's CRC of every byte before it (0: the writer set none)."""
        want = struct.unpack_from("<I", mv, pos + 9)[0]
        if want == 0:
            return
        got = 0
        for a in range(0, pos, _RELEASE_BYTES):  # piece by piece, each released once summed
            b = min(pos, a + _RELEASE_BYTES)
            got = zlib.crc32(mv[a:b], got)
            self._release(b, since=a)
        if got != want:
            raise BagError(f"{self.path}: data section CRC mismatch (the data-end record at "
                           f"byte {pos} says 0x{want:08x}, the bytes before it give "
                           f"0x{got:08x}): the file is damaged; refusing to read it")

    def _where(self, pos: int) -> str:
        if self.chunk_pos is None:
            return f"{self.path}: record at byte {pos}"
        return f"{self.path}: record at byte {pos} of the chunk at byte {self.chunk_pos}"

    def _report(self, pos: int) -> None:
        if self.progress is not None:
            done = self.s["bytes_done"] + pos
            try:
                self.progress(min(1.0, done / max(1, self.s["bytes_total"])))
            except Exception:  # noqa: BLE001 - a broken progress callback must not stop a read
                self.progress = None

    # ---- records ----

    def _record(self, op: int, buf, pos: int, end: int) -> None:
        """Take in a record other than a chunk, from the data section or inside a chunk."""
        if op == Opcode.MESSAGE:
            self._message(*read_message(buf, pos, end))
        elif op == Opcode.SCHEMA:
            sch = read_record(Schema, buf[pos + 9:end])
            new = (sch.name, sch.encoding, bytes(sch.data))
            old = self.schemas.setdefault(sch.id, new)
            if old != new:
                raise BagError(f"{self._where(pos)}: schema {sch.id} redefined ('{old[0]}' "
                               f"before, '{sch.name}' now): a damaged bag; refusing to read it")
        elif op == Opcode.CHANNEL:
            self._channel(read_record(Channel, buf[pos + 9:end]), pos)
        elif op == Opcode.METADATA:
            meta = read_record(Metadata, buf[pos + 9:end])
            if meta.name == NFODD_METADATA_NAME:
                self.s["nfodd_meta"] = meta.metadata

    def _channel(self, ch: Channel, pos: int) -> None:
        """Register a channel record: an id redefined or a topic named twice is refused."""
        new = (ch.topic, ch.schema_id, ch.message_encoding, dict(ch.metadata))
        old = self.channels.setdefault(ch.id, new)
        if old != new:
            raise BagError(f"{self._where(pos)}: channel {ch.id} redefined (topic '{old[0]}' "
                           f"before, '{ch.topic}' now): a damaged bag; refusing to read it")
        if old is not new:
            return  # the same definition again (some writers repeat it)
        other = self.topic_cid.setdefault(ch.topic, ch.id)
        if other != ch.id:
            raise BagError(f"{self._where(pos)}: channel {ch.id} names topic '{ch.topic}', "
                           f"already channel {other}'s: a damaged bag (two channels of one "
                           f"topic are never merged); refusing to read it")
        name = self.schemas.get(ch.schema_id, ("",))[0]
        typ = name
        if ch.message_encoding != "cdr" and name in _DECODED_TYPES:
            self.out.warnings.append(
                f"{self.path.name}: channel {ch.id} ({ch.topic}) has message encoding "
                f"'{ch.message_encoding}', not cdr: its messages are kept undecoded")
            typ = ""
        known = self.s["types"].setdefault(ch.topic, typ)
        if known != typ:
            raise BagError(f"{self._where(pos)}: topic '{ch.topic}' is [{typ}] here but "
                           f"[{known}] in an earlier file; refusing to merge them")
        self.out.topics.setdefault(ch.topic, name)

    def _message(self, cid: int, lt: int, payload: bytes) -> None:
        self._note_time(lt, lt)
        ch = self.channels.get(cid)
        if ch is None:
            self.s["orphans"] += 1
            return
        self.s["counts"][ch[0]] = self.s["counts"].get(ch[0], 0) + 1
        if self.want is None or ch[0] in self.want:
            self.s["var"].setdefault(ch[0], []).append((lt, payload))

    def _note_time(self, lo: int, hi: int) -> None:
        s = self.s
        s["t_min"] = lo if s["t_min"] is None else min(s["t_min"], lo)
        s["t_max"] = hi if s["t_max"] is None else max(s["t_max"], hi)

    def _chunk(self, body: memoryview) -> None:
        chunk = read_record(Chunk, body)
        if chunk.compression not in ("", "zstd", "lz4"):
            raise BagError(f"{self.path}: unsupported chunk compression '{chunk.compression}'")
        if chunk.compression == "zstd" and zstd is None:
            raise BagError("this bag uses zstd compression: install the 'zstandard' package")
        if chunk.compression == "lz4" and lz4 is None:
            raise BagError("this bag uses lz4 compression: install the 'lz4' package")
        stream, n = get_chunk_data_stream(chunk, validate_crc=True)
        if n != chunk.uncompressed_size:
            raise ValueError(f"chunk decompressed to {n} bytes, "
                             f"expected {chunk.uncompressed_size}")
        self._parse_records(stream.read(n) if n else b"")

    def _parse_records(self, data: bytes) -> None:
        n = len(data)
        size = FIXED_REC.itemsize
        fixed_parts = []
        pos = 0
        chans = self.channels
        want = self.want
        mv = memoryview(data)
        while pos < n:
            # hot path: a run of consecutive 43-byte message records, one numpy view
            if n - pos >= size and data[pos] == Opcode.MESSAGE and _LEN_AT(data, pos + 1)[0] == \
                    FIXED_LEN:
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
            if op in (Opcode.MESSAGE, Opcode.SCHEMA, Opcode.CHANNEL):
                self._record(op, mv, pos, end)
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
            sel = ch == cid
            if info is None:
                self.s["orphans"] += int(np.count_nonzero(sel))
                continue
            topic = info[0]
            self.s["counts"][topic] = self.s["counts"].get(topic, 0) + int(np.count_nonzero(sel))
            if want is not None and topic not in want:
                continue
            parts = self.s["fixed"].get(topic)
            if parts is None:
                parts = self.s["fixed"][topic] = _Parts()
            parts.add(lts[sel], fx["enc"][sel], fx["val"][sel])


#: values a :class:`_Parts` block holds (8 MB): a long bag's values sit in a few large blocks
#: instead of one small array per chunk and topic, which left the heap fragmented
_BLOCK_VALUES = 1 << 20


class _Parts(list):
    """
    One channel's fixed-size messages, chunk by chunk: a list of :func:`_fixed_part` triples.

    The values of each part are a view into a block (4096 values, doubling up to
    :data:`_BLOCK_VALUES`; a new block when a part does not fit in the rest of the last one).
    """

    def __init__(self):
        super().__init__()
        self._block: Optional[np.ndarray] = None
        self._used = 0

    def add(self, lt: np.ndarray, enc: np.ndarray, val: np.ndarray) -> None:
        n = val.size
        if self._block is None or self._used + n > self._block.size \
                or self._block.dtype != val.dtype:
            size = 4096 if self._block is None else min(2 * self._block.size, _BLOCK_VALUES)
            self._block = np.empty(max(n, size), dtype=val.dtype)
            self._used = 0
        view = self._block[self._used:self._used + n]
        view[...] = val
        self._used += n
        self.append(_fixed_part(lt, enc, view))


def _fixed_part(lt: np.ndarray, enc: np.ndarray, val: np.ndarray):
    """
    One chunk's fixed-size messages of one channel, as kept until the end of the read.

    ``(log times or (first log time, count), encodings or None, 8-byte values)``: log times
    one sample apart are kept as their first and count, and the encodings only if some
    message is big-endian (its value is swapped where it is decoded), so a per-sample topic
    costs 8 bytes a message while the bag is read.
    """
    n = lt.size
    if n and int(lt[-1]) - int(lt[0]) == (n - 1) * SAMPLE_PERIOD_NS and (
            n < 3 or bool(np.all(np.diff(lt) == SAMPLE_PERIOD_NS))):
        lt = (int(lt[0]), n)
    return lt, (enc if bool(np.any(enc != ENC_LE)) else None), val


def _part_times(lt) -> np.ndarray:
    if isinstance(lt, tuple):
        return lt[0] + np.arange(lt[1], dtype=np.uint64) * np.uint64(SAMPLE_PERIOD_NS)
    return lt


def _one_run(parts: list) -> Optional[Tuple[int, int]]:
    """(first log time, count) if the parts' log times are consecutive samples, else None."""
    first, count = None, 0
    for lt, _, _ in parts:
        if not isinstance(lt, tuple):
            return None
        if first is None:
            first = lt[0]
        elif lt[0] != first + count * SAMPLE_PERIOD_NS:
            return None
        count += lt[1]
    return (first, count) if first is not None else None


def _fixed_topic(typ: str, parts: list, var: list, topic: str, out: BagData) -> None:
    """Float64 / UInt64 values of one channel: numpy runs plus any odd-sized messages."""
    dtype = np.float64 if typ == msgtypes.FLOAT64 else np.uint64
    run = None if var else _one_run(parts)
    val_list = []
    for lt_a, enc_a, val_a in parts:
        v = val_a.view("<u8") if typ == msgtypes.UINT64 else val_a
        if enc_a is not None:
            be = enc_a != ENC_LE
            v = v.copy()
            v[be] = v[be].byteswap()
        val_list.append(v)
    if run is not None:  # the common case: no log-time array, one copy of the values
        v_all = np.concatenate(val_list)  # a copy: the parts' blocks are freed with them
        parts.clear()
        val_list.clear()
        if typ == msgtypes.FLOAT64:
            out.float64[topic] = v_all.astype(np.float64, copy=False)
        else:
            out.uint64[topic] = v_all
        out.log_time_ns.set_run(topic, *run)
        return
    lt_list = [_part_times(p[0]) for p in parts]
    if var:
        dec = decode_float64 if typ == msgtypes.FLOAT64 else decode_uint64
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
        val_list.append(np.array(vv, dtype=dtype))
    lt_all = np.concatenate(lt_list) if lt_list else np.zeros(0, np.uint64)
    v_all = np.concatenate(val_list) if val_list else np.zeros(0, dtype)
    if lt_all.size > 1 and np.any(np.diff(lt_all.view(np.int64)) < 0):
        o = np.argsort(lt_all, kind="stable")
        lt_all, v_all = lt_all[o], v_all[o]
    if typ == msgtypes.FLOAT64:
        out.float64[topic] = v_all.astype(np.float64, copy=False)
    else:
        out.uint64[topic] = v_all
    out.log_time_ns[topic] = lt_all.astype(np.int64)


def _weights_topic(var: list, topic: str, out: BagData) -> None:
    var = sorted(var, key=lambda x: x[0])
    ks, ws, bad = [], [], 0
    for _, payload in var:
        try:
            _, k, _, w = msgtypes.decode_filter_weights(payload)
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


class _AllBut:
    """The topics to decode when ``read_bag(exclude=...)``: every one but those."""

    def __init__(self, exclude: Iterable[str]):
        self._exclude = frozenset(exclude)

    def __contains__(self, topic) -> bool:
        return topic not in self._exclude


def read_bag(bag: Union[str, os.PathLike], topics: Optional[Iterable[str]] = None,
             progress: Optional[Callable[[float], None]] = None,
             require_topics: Optional[Iterable[str]] = None,
             exclude: Optional[Iterable[str]] = None) -> BagData:
    """
    Read a bag directory (or one ``.mcap`` file) into numpy arrays.

    ``topics``: decode only these (None: all); ``exclude``: decode all but these (their
    message counts are still counted; a long bag's analysis leaves out what it does not
    use). ``progress(fraction)`` is called as file bytes
    are consumed. ``require_topics``: raise :class:`BagError` if any of them is absent.
    Raises :class:`BagError` for a missing, empty, non-MCAP or unreadable bag. A truncated file
    is read up to its last complete chunk, with ``truncated`` set and a warning.
    """
    files, meta, warnings = md.resolve_bag(bag)
    out = BagData(path=str(bag), warnings=list(warnings), metadata=meta,
                  files=[str(f) for f in files])
    want = set(topics) if topics is not None else _AllBut(exclude) if exclude else None
    state = {"types": {}, "fixed": {}, "var": {}, "counts": {}, "orphans": 0,
             "t_min": None, "t_max": None, "nfodd_meta": None, "any_chunk": False,
             "bytes_done": 0, "bytes_total": sum(f.stat().st_size for f in files)}
    for fpath in files:
        _FileReader(fpath, want, progress, out, state).run()
        state["bytes_done"] += fpath.stat().st_size

    out.custom_data.update(md.custom_data_of(meta))
    if state["nfodd_meta"]:
        out.custom_data.update(state["nfodd_meta"])
    out.start_time_ns, out.end_time_ns = state["t_min"], state["t_max"]
    out.message_counts = dict(state["counts"])
    for t in out.topics:
        out.message_counts.setdefault(t, 0)

    if state["orphans"]:
        out.warnings.append(f"{state['orphans']} message(s) on channel ids no channel record "
                            f"declared: skipped")
    for topic, typ in state["types"].items():
        if want is not None and topic not in want:
            continue
        parts = state["fixed"].pop(topic, [])  # freed topic by topic
        var = state["var"].get(topic, [])
        if parts and typ not in _FIXED_TYPES:
            # other 12-byte messages (e.g. Clock, Time) took the fixed-record path: back to bytes
            for lt_a, enc_a, val_a in parts:
                lt_a = _part_times(lt_a)
                raw = np.empty(lt_a.size, dtype=[("enc", "<u4"), ("val", "<f8")])
                raw["enc"] = ENC_LE if enc_a is None else enc_a
                raw["val"] = val_a
                b = raw.tobytes()
                var = var + [(int(lt), b[12 * i:12 * i + 12]) for i, lt in enumerate(lt_a)]
            var.sort(key=lambda x: x[0])
            parts = []
        if typ in _FIXED_TYPES:
            _fixed_topic(typ, parts, var, topic, out)
        elif typ == msgtypes.FILTER_WEIGHTS:
            _weights_topic(var, topic, out)
        else:
            out.other[topic] = list(var)
            out.log_time_ns[topic] = np.array([lt for lt, _ in var], dtype=np.int64)

    if topics is not None:
        out.missing_topics = sorted(t for t in want if t not in out.topics)
    if require_topics is not None:
        missing = sorted(t for t in require_topics if t not in out.topics)
        if missing:
            raise BagError(f"{bag}: missing topic(s) {', '.join(missing)} "
                           f"(not a bag of this scenario, or recorded by another program?)")
    if not out.topics and not out.truncated:
        out.warnings.append(f"{bag}: the bag contains no topics")
    _align(bag, out)
    return out


def _align(bag, out: BagData) -> None:
    """
    Never line up shifted signals: the n-th message of every per-sample topic is sample n.

    The graph's recorder lists what it saw in custom_data ``sample_gaps``: a misalignment
    (a topic carried more messages than the run has samples: a node rejoined) is a
    :class:`BagError`; a gap is a warning. Per-sample topics of different lengths (a run that
    ended in a fault: the plant goes on until the head is parked after the controller stopped)
    keep every sample, with a warning: the n-th message is sample n on every topic, so they
    stay aligned from sample 0 and an analysis uses the samples it has. A recording that starts
    late (its first log time is not 0) is placed by its log times (``analyse.place_samples``).
    """
    try:
        gaps = [str(g) for g in json.loads(out.custom_data.get("sample_gaps", "[]") or "[]")]
    except (ValueError, TypeError):
        gaps = ["custom_data sample_gaps is not a JSON list"]
    shifted = [g for g in gaps if g.startswith("sample misalignment")]
    if shifted:
        raise BagError(f"{bag}: the recorder found shifted samples ({shifted[0]}); refusing "
                       f"to line the topics up")
    for g in gaps:
        out.warnings.append(f"recorder: {g}")
    lengths = {t: len(v) for t, v in out.float64.items() if t in T.PER_SAMPLE_TOPICS}
    if len(set(lengths.values())) > 1:
        short = min(lengths, key=lengths.get)
        long_ = max(lengths, key=lengths.get)
        starts = {t: out.log_time_ns.first(t) for t in lengths
                  if lengths[t] and t in out.log_time_ns}
        where = ("aligned from sample 0" if not any(starts.values()) else
                 "placed by their log times (the analysis does, nfodd analyse)")
        out.warnings.append(f"per-sample topics of different lengths ({short}: "
                            f"{lengths[short]}, {long_}: {lengths[long_]}): each keeps its "
                            f"samples, {where}")


def bag_summary(data: BagData) -> str:
    """Human-readable multi-line summary of a read bag (topics, counts, duration)."""
    lines = [f"bag: {data.path}", f"files: {', '.join(data.files)} ({data.file_size} bytes, "
             f"{data.chunks} chunks)", f"duration: {data.duration_s:.4f} s"]
    for t, typ in sorted(data.topics.items()):
        lines.append(f"  {t}  [{typ}]  {data.message_counts.get(t, 0)} msgs")
    return "\n".join(lines)
