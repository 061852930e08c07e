"""Real-time factor (simulated s per wall s) of the full ROS 2 node graph with recording on.

    source scripts/env.sh && python benchmarks/bench_graph.py [--duration 3] [--scenario NAME]
        [--mode processes|composed|both] [--domain 170]

Reports, per mode, the recorder's wall time (first sample to complete bag) and the whole
launch (process start, discovery, teardown), next to the in-process runner on the same scenario,
and each process's CPU time per sample (user + system, all threads, from its log's ``cost:``
line). ``benchmarks/bench_dds_hop.py`` gives the DDS floor under these figures.
"""

from __future__ import annotations

import argparse
import re
import sys
import tempfile
import time
from pathlib import Path

from nfodd_bringup.graph import run_graph
from nfodd_bringup.inprocess import run_inprocess
from nfodd_bringup.scenarios import load_scenario


_COST = re.compile(rb"^\[(\w+)\] cost: ([0-9.]+) us CPU per sample", re.M)


def process_costs(log_dir: Path) -> dict:
    """{process: CPU us per sample} from the nodes' end-of-run ``cost:`` log lines."""
    out = {}
    for log in sorted(log_dir.glob("*.log")):
        for m in _COST.finditer(log.read_bytes()):
            out[m.group(1).decode()] = float(m.group(2))
    return out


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
            costs = process_costs(Path(d) / "logs")
        print(f"  graph {mode:<13} : {r.wall_s:7.2f} s wall  real-time factor {a.duration / r.wall_s:6.2f}"
              f"   (whole launch {total:.1f} s: {a.duration / total:.2f})")
        if costs:
            parts = ", ".join(f"{n} {c:.0f}" for n, c in costs.items())
            print(f"      CPU us per sample: {parts}; total {sum(costs.values()):.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
