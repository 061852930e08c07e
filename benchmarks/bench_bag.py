"""Benchmark (not a test): write and read a 60 s nfodd bag (600 000 samples x 11 Float64 topics).

Run: ``source scripts/env.sh && python benchmarks/bench_bag.py [seconds] [compare_seconds]``
(the bag code takes message definitions from the installed ``share/*/msg`` files, so it needs
the ament prefixes that env.sh sets).

Reports the per-message cost of BagWriter.write_float64 (the recorder's hot path, measured
including the Python loop that calls it), of write_float64_block, the file size and the time
read_bag takes to decode everything; wall time and the process's CPU time (the machine may be
shared). Then, on ``compare_seconds`` of data (default 2 s = 220 000 messages), the same work
through the libraries: ``mcap.writer.Writer.add_message`` and ``rosbags.rosbag2.Writer.write``
with the same 12-byte CDR payloads, and reading with ``mcap.reader`` ``iter_messages`` and
``rosbags.rosbag2.Reader.messages`` plus ``rosbags`` ``deserialize_cdr``.
"""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
import time
from typing import Callable, Dict, Tuple

import numpy as np

from nfodd_bringup.bag import BagWriter, read_bag
from nfodd_common import topics as T
from nfodd_common.cdr import encode_float64

FLOAT64 = T.FLOAT64_TYPE


def _timed(fn: Callable[[], object]) -> Tuple[float, float, object]:
    w0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    return time.perf_counter() - w0, time.process_time() - c0, out


def _report(label: str, wall: float, cpu: float, nmsg: int, extra: str = "") -> None:
    print(f"{label}: {wall:.2f} s wall, {cpu:.2f} s CPU = {cpu / nmsg * 1e6:.3f} us/msg CPU"
          f"{extra}")


def _signals(n: int, names) -> Dict[str, np.ndarray]:
    t = np.arange(n) * 1e-4
    rng = np.random.default_rng(1)
    # plausible signals: a 90 Hz runout plus measurement noise (compresses like real data)
    return {name: (1000.0 * np.sin(2 * np.pi * 90.0 * t + i) + rng.normal(0, 5, n))
            for i, name in enumerate(names)}


def _write_per_message(bag: str, cols, names, n: int) -> None:
    lists = [cols[name].tolist() for name in names]
    with BagWriter(bag, custom_data={"scenario": "benchmark"}) as w:
        wf = w.write_float64
        for k in range(n):
            for name, col in zip(names, lists):
                wf(name, k, col[k])
            if k % 100 == 0:
                w.write_filter_weights(T.MODEL_WEIGHTS, k, np.zeros(100))
                w.write_filter_weights(T.CONTROLLER_WEIGHTS, k, np.zeros(100))


def _compare(tmp: str, names, n: int) -> None:
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer
    from rosbags.rosbag2 import Reader, StoragePlugin
    from rosbags.rosbag2 import Writer as RbWriter
    from rosbags.typesys import Stores, get_typestore

    cols = _signals(n, names)
    lists = [cols[name].tolist() for name in names]
    nmsg = n * len(names)
    print(f"--- libraries, {nmsg} Float64 messages ({n / 1e4:g} s) ---")
    ours = os.path.join(tmp, "cmp_ours")

    def ours_write():
        with BagWriter(ours) as w:
            wf = w.write_float64
            for k in range(n):
                for name, col in zip(names, lists):
                    wf(name, k, col[k])

    wall, cpu, _ = _timed(ours_write)
    _report("BagWriter.write_float64", wall, cpu, nmsg)

    def mcap_write():
        with open(os.path.join(tmp, "cmp_mcap.mcap"), "wb") as f:
            w = Writer(f, compression=CompressionType.ZSTD)
            w.start(profile="ros2", library="bench")
            sid = w.register_schema(FLOAT64, "ros2msg", b"float64 data\n")
            cids = [w.register_channel(name, "cdr", sid) for name in names]
            add = w.add_message
            for k in range(n):
                t = k * 100_000
                for cid, col in zip(cids, lists):
                    add(cid, log_time=t, data=encode_float64(col[k]), publish_time=t)
            w.finish()

    wall, cpu, _ = _timed(mcap_write)
    _report("mcap Writer.add_message", wall, cpu, nmsg)

    ts = get_typestore(Stores.ROS2_JAZZY)

    def rosbags_write():
        with RbWriter(os.path.join(tmp, "cmp_rosbags"), version=8,
                      storage_plugin=StoragePlugin.MCAP) as w:
            conns = [w.add_connection(name, FLOAT64, typestore=ts) for name in names]
            write = w.write
            for k in range(n):
                t = k * 100_000
                for c, col in zip(conns, lists):
                    write(c, t, encode_float64(col[k]))

    wall, cpu, _ = _timed(rosbags_write)
    _report("rosbags Writer.write", wall, cpu, nmsg)

    wall, cpu, data = _timed(lambda: read_bag(ours))
    ok = all(np.array_equal(data.float64[name], cols[name]) for name in names)
    _report("read_bag", wall, cpu, nmsg, f"; values identical: {ok}")

    def mcap_read():
        vals = {name: [] for name in names}
        with open(os.path.join(ours, "cmp_ours_0.mcap"), "rb") as f:
            for _, ch, msg in make_reader(f).iter_messages():
                vals[ch.topic].append(ts.deserialize_cdr(msg.data, FLOAT64).data)
        return vals

    wall, cpu, vals = _timed(mcap_read)
    ok = all(np.array_equal(vals[name], cols[name]) for name in names)
    _report("mcap iter_messages + rosbags deserialize_cdr", wall, cpu, nmsg,
            f"; values identical: {ok}")

    def rosbags_read():
        vals = {name: [] for name in names}
        with Reader(ours) as r:
            for con, _, raw in r.messages():
                vals[con.topic].append(ts.deserialize_cdr(raw, FLOAT64).data)
        return vals

    wall, cpu, vals = _timed(rosbags_read)
    ok = all(np.array_equal(vals[name], cols[name]) for name in names)
    _report("rosbags Reader.messages + deserialize_cdr", wall, cpu, nmsg,
            f"; values identical: {ok}")


def main() -> None:
    seconds = float(sys.argv[1]) if len(sys.argv) > 1 else 60.0
    compare_seconds = float(sys.argv[2]) if len(sys.argv) > 2 else 2.0
    n = int(round(seconds * 10_000))
    names = list(T.PER_SAMPLE_TOPICS)
    cols = _signals(n, names)
    nmsg = n * len(names)
    tmp = tempfile.mkdtemp(prefix="bench_bag_")
    try:
        bag = os.path.join(tmp, "per_message")
        wall, cpu, _ = _timed(lambda: _write_per_message(bag, cols, names, n))
        size = os.path.getsize(os.path.join(bag, "per_message_0.mcap"))
        _report(f"write_float64 ({nmsg} msgs, incl. loop, compression, close)", wall, cpu, nmsg,
                f"; file {size / 1e6:.1f} MB ({size / nmsg:.1f} B/msg)")

        bag2 = os.path.join(tmp, "block")

        def block():
            with BagWriter(bag2) as w:
                w.write_float64_block(0, cols)

        wall, cpu, _ = _timed(block)
        _report("write_float64_block", wall, cpu, nmsg)

        wall, cpu, data = _timed(lambda: read_bag(bag))
        ok = all(np.array_equal(data.float64[name], cols[name]) for name in names)
        _report("read_bag", wall, cpu, nmsg, f" ({nmsg / wall / 1e6:.1f} M msg/s wall); "
                f"values identical: {ok}; truncated={data.truncated}")
        wall, cpu, _ = _timed(lambda: read_bag(bag, topics=[T.LDV_FLYING_HEIGHT_NM]))
        _report("read_bag (one topic)", wall, cpu, nmsg)
        if compare_seconds > 0:
            _compare(tmp, names, int(round(compare_seconds * 10_000)))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
