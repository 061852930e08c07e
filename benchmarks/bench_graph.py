"""Real-time factor (simulated s per wall s) of the full ROS 2 node graph with recording on.

    source scripts/env.sh && python benchmarks/bench_graph.py [--duration 3] [--scenario NAME]
        [--mode processes|composed|both] [--domain 170] [--real-time-factor 0]

Reports, per mode, the recorder's wall time (first sample to complete bag) and the whole
launch (process start, discovery, teardown), next to the in-process runner on the same scenario,
and each process's CPU time per sample (user + system, all threads, from its log's ``cost:``
line). ``benchmarks/bench_dds_hop.py`` gives the DDS floor under these figures.

``--real-time-factor 1`` paces the plant to the wall clock (the default of a plant started by
hand; the experiments run at 0, as fast as possible): the figure is then how close the graph
holds simulated time to wall time, e.g. ``--mode composed --duration 10 --real-time-factor 1``
for the "within 5 % of wall time over 10 s" check (deviation printed).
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
    ap.add_argument("--real-time-factor", type=float, default=0.0,
                    help="plant pacing (0: as fast as possible, the experiments; 1: real time)")
    a = ap.parse_args(argv)
    scn = load_scenario(a.scenario, duration_s=a.duration)
    ref = run_inprocess(scn)
    pacing = f"paced at {a.real_time_factor:g}x" if a.real_time_factor > 0 else "not paced"
    print(f"scenario {scn.name}, {a.duration:g} s simulated, plant {pacing}")
    print(f"  in-process          : {ref.wall_s:7.2f} s wall  real-time factor {ref.real_time_factor:6.2f}")
    modes = ("processes", "composed") if a.mode == "both" else (a.mode,)
    for mode in modes:
        with tempfile.TemporaryDirectory(prefix="nfodd-bench-") as d:
            t0 = time.monotonic()
            r = run_graph(scn, Path(d), domain_id=a.domain, composed=(mode == "composed"),
                          real_time_factor=a.real_time_factor)
            total = time.monotonic() - t0
            costs = process_costs(Path(d) / "logs")
        print(f"  graph {mode:<13} : {r.wall_s:7.2f} s wall  real-time factor {a.duration / r.wall_s:6.2f}"
              f"   (whole launch {total:.1f} s: {a.duration / total:.2f})")
        if a.real_time_factor > 0:
            achieved = a.duration / r.wall_s
            print(f"      pacing: target {a.real_time_factor:g}, achieved {achieved:.4f} "
                  f"({100 * (achieved / a.real_time_factor - 1):+.2f} % over {a.duration:g} s "
                  "simulated)")
        if costs:
            parts = ", ".join(f"{n} {c:.0f}" for n, c in costs.items())
            print(f"      CPU us per sample: {parts}; total {sum(costs.values()):.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
