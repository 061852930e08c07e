"""Real-time factor (simulated s per wall s) of the full ROS 2 node graph with recording on.

    source scripts/env.sh && python benchmarks/bench_graph.py [--duration 3] [--scenario NAME]
        [--mode processes|composed|both] [--domain 170]

Reports, per mode, the recorder's wall time (first sample to complete bag) and the whole
launch (process start, discovery, teardown), next to the in-process runner on the same scenario.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

from nfodd_bringup.graph import run_graph
from nfodd_bringup.inprocess import run_inprocess
from nfodd_bringup.scenarios import load_scenario


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default="flying-height-1650")
    ap.add_argument("--duration", type=float, default=3.0)
    ap.add_argument("--mode", choices=("processes", "composed", "both"), default="both")
    ap.add_argument("--domain", type=int, default=170)
    a = ap.parse_args(argv)
    scn = load_scenario(a.scenario, duration_s=a.duration)
    ref = run_inprocess(scn)
    print(f"scenario {scn.name}, {a.duration:g} s simulated")
    print(f"  in-process          : {ref.wall_s:7.2f} s wall  real-time factor {ref.real_time_factor:6.2f}")
    modes = ("processes", "composed") if a.mode == "both" else (a.mode,)
    for mode in modes:
        with tempfile.TemporaryDirectory(prefix="nfodd-bench-") as d:
            t0 = time.monotonic()
            r = run_graph(scn, Path(d), domain_id=a.domain, composed=(mode == "composed"))
            total = time.monotonic() - t0
        print(f"  graph {mode:<13} : {r.wall_s:7.2f} s wall  real-time factor {a.duration / r.wall_s:6.2f}"
              f"   (whole launch {total:.1f} s: {a.duration / total:.2f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
