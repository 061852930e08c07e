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
The bytes of the writer's chunks and summary, built with numpy: no file, no state.

:class:`.writer.BagWriter` buffers messages and owns the file (write errors, the cut back to
the last complete record, metadata.yaml); this module turns what it buffered into bytes:

* :func:`float64_records`: the buffered std_msgs/Float64 samples as :data:`.records.FIXED_REC`
  Message records (43 bytes each) in log-time order: one array operation for a chunk instead
  of a Python object per message (``mcap.writer.Writer.add_message`` costs ~6 us a message,
  ~40 s for a 60 s run; ``python benchmarks/bench_bag.py`` measures both).
* :func:`chunk_records`: those records with the other messages (FilterWeights, Clock, UInt64;
  framed by :func:`.records.message_record`) inserted at their log time, and the offset of every
  record in the chunk, for the message indexes.
* :func:`summary_section`: the summary groups, their Summary Offset records and the Footer
  (``mcap`` records, with the summary CRC the MCAP spec defines).
"""

from __future__ import annotations

import zlib
from typing import Iterable, List, Sequence, Tuple

import numpy as np
from mcap.records import Footer, SummaryOffset

from .records import (ENC_LE, FIXED_LEN, FIXED_REC, SAMPLE_PERIOD_NS, BagError, Opcode,
                      message_record, record_bytes)

#: One other (not Float64) message buffered for a chunk: (log time, channel id, payload, seq).
Extra = Tuple[int, int, bytes, int]


def float64_records(blocks: Sequence[Tuple[np.ndarray, np.ndarray, int]]
                    ) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Return ``(records, log times, channel ids)`` of Float64 samples, sorted by log time.

    ``blocks`` are ``(sample indexes, values, channel id)``; the log time of sample k is
    k x 100 us and its sequence number k (mod 2**32). Ties keep the order of ``blocks``.
    """
    if not blocks:
        return np.empty(0, dtype=FIXED_REC), np.zeros(0, np.uint64), np.zeros(0, np.uint16)
    k = np.concatenate([b[0] for b in blocks])
    if k.size and k.min() < 0:
        raise BagError("negative sample index")
    lt = k.astype(np.uint64) * np.uint64(SAMPLE_PERIOD_NS)
    v = np.concatenate([b[1] for b in blocks])
    c = np.concatenate([np.full(b[0].size, b[2], dtype=np.uint16) for b in blocks])
    if c.size > 1 and (np.any(np.diff(lt.view(np.int64)) < 0) or len(blocks) > 1):
        order = np.argsort(lt, kind="stable")
        lt, v, c, k = lt[order], v[order], c[order], k[order]
    rec = np.empty(lt.size, dtype=FIXED_REC)
    rec["op"] = Opcode.MESSAGE
    rec["len"] = FIXED_LEN
    rec["ch"] = c
    rec["seq"] = (k & 0xFFFFFFFF).astype(np.uint32)
    rec["lt"] = lt
    rec["pt"] = lt
    rec["enc"] = ENC_LE
    rec["val"] = v
    return rec, lt, c


def chunk_records(rec: np.ndarray, lt: np.ndarray, c: np.ndarray, extras: Sequence[Extra]
                  ) -> Tuple[bytes, np.ndarray, np.ndarray, np.ndarray]:
    """
    Return a chunk's records and, per message, its log time, channel id and offset.

    ``rec``/``lt``/``c`` are :func:`float64_records`' output; ``extras`` must be sorted by log
    time. An extra message goes after the Float64 records of the same log time. The per-message
    arrays hold the Float64 messages first, then the extras (their order in the chunk is by
    offset).
    """
    n = lt.size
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
            erec = message_record(ecid, seq, elt, payload)
            ex_off.append(p * size + inserted)
            ex_lt.append(elt)
            ex_ch.append(ecid)
            pieces.append(erec)
            inserted += len(erec)
    if prev < n:
        pieces.append(recbytes[prev * size:])
        shift[prev:] = inserted
    data = b"".join(pieces) if len(pieces) != 1 else pieces[0]
    offsets = np.arange(n, dtype=np.uint64) * np.uint64(size) + shift
    all_lt = np.concatenate([lt, np.array(ex_lt, dtype=np.uint64)])
    all_ch = np.concatenate([c, np.array(ex_ch, dtype=np.uint16)])
    all_off = np.concatenate([offsets, np.array(ex_off, dtype=np.uint64)])
    return data, all_lt, all_ch, all_off


def summary_section(summary_start: int, groups: Iterable[Tuple[int, Iterable]]
                    ) -> Tuple[bytes, bytes]:
    """
    Return ``(summary, footer)`` of a summary section starting at file offset ``summary_start``.

    ``groups`` are ``(opcode, records)``; an empty group is left out. The summary holds the
    groups and then one Summary Offset record per group; the footer's CRC covers the summary
    and the footer up to the CRC field (MCAP spec).
    """
    bodies: List[bytes] = []
    offsets: List[SummaryOffset] = []
    length = 0
    for opcode, records in groups:
        body = b"".join(record_bytes(r) for r in records)
        if body:
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + length,
                                         group_length=len(body)))
            bodies.append(body)
            length += len(body)
    summary = b"".join(bodies) + b"".join(record_bytes(o) for o in offsets)
    footer = Footer(summary_start=summary_start, summary_offset_start=summary_start + length,
                    summary_crc=0)
    footer.summary_crc = zlib.crc32(record_bytes(footer)[:-4], zlib.crc32(summary))
    return summary, record_bytes(footer)
