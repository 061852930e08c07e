"""Benchmark (not a test): write and read a 60 s nfodd bag (600 000 samples x 11 Float64 topics).

Run: PYTHONPATH=src/nfodd_common:src/nfodd_bringup python benchmarks/bench_bag.py [seconds]
Reports the per-message cost of BagWriter.write_float64 (the recorder's hot path, measured
including the Python loop that calls it), of write_float64_block, the file size and the time
read_bag takes to decode everything.
"""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
import time

import numpy as np

from nfodd_bringup.bag import BagWriter, read_bag
from nfodd_common import topics as T


def main() -> None:
    seconds = float(sys.argv[1]) if len(sys.argv) > 1 else 60.0
    n = int(round(seconds * 10_000))
    names = list(T.PER_SAMPLE_TOPICS)
    t = np.arange(n) * 1e-4
    rng = np.random.default_rng(1)
    # plausible signals: a 90 Hz runout plus measurement noise (compresses like real data)
    cols = {name: (1000.0 * np.sin(2 * np.pi * 90.0 * t + i) + rng.normal(0, 5, n))
            for i, name in enumerate(names)}
    tmp = tempfile.mkdtemp(prefix="bench_bag_")
    try:
        bag = os.path.join(tmp, "per_message")
        lists = [cols[name].tolist() for name in names]
        t0 = time.perf_counter()
        with BagWriter(bag, custom_data={"scenario": "benchmark"}) as w:
            wf = w.write_float64
            for k in range(n):
                for name, col in zip(names, lists):
                    wf(name, k, col[k])
                if k % 100 == 0:
                    w.write_filter_weights(T.MODEL_WEIGHTS, k, np.zeros(100))
                    w.write_filter_weights(T.CONTROLLER_WEIGHTS, k, np.zeros(100))
        t_write = time.perf_counter() - t0
        nmsg = n * len(names)
        size = os.path.getsize(os.path.join(bag, "per_message_0.mcap"))
        print(f"write_float64: {nmsg} msgs in {t_write:.2f} s = {t_write / nmsg * 1e6:.3f} us/msg "
              f"(incl. loop, compression, close); file {size / 1e6:.1f} MB "
              f"({size / nmsg:.1f} B/msg)")

        bag2 = os.path.join(tmp, "block")
        t0 = time.perf_counter()
        with BagWriter(bag2) as w:
            w.write_float64_block(0, cols)
        t_block = time.perf_counter() - t0
        print(f"write_float64_block: {t_block:.2f} s = {t_block / nmsg * 1e6:.3f} us/msg")

        t0 = time.perf_counter()
        data = read_bag(bag)
        t_read = time.perf_counter() - t0
        ok = all(np.array_equal(data.float64[name], cols[name]) for name in names)
        print(f"read_bag: {t_read:.2f} s for {nmsg} msgs ({nmsg / t_read / 1e6:.1f} M msg/s); "
              f"values identical: {ok}; truncated={data.truncated}")
        t0 = time.perf_counter()
        read_bag(bag, topics=[T.LDV_FLYING_HEIGHT_NM])
        print(f"read_bag (one topic): {time.perf_counter() - t0:.2f} s")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
