"""Real-time factor of the node graph split over two "hosts", with 0 / 0.2 / 1 ms of link delay.

    source scripts/env.sh && python benchmarks/bench_two_hosts.py [--duration 1]
        [--delays 0,0.2,1] [--domain 171] [--scenario NAME] [--no-baseline] [--link auto|netem|delay-line]

As root (``ip netns add``, ``tc``). Two network namespaces joined by a veth pair
(tests/netns_pair.py): plant_sim + ldv_sensors in one, adaptive_modeler + inverse_controller +
recorder in the other, DDS over UDPv4 only. For each delay D, ``tc netem delay D`` goes on
*both* veth ends (each direction is delayed by D, a round trip by 2 D); on a kernel without
sch_netem the delays come from a user-space delay line between TUN devices instead
(tests/delay_line.py, ``--link delay-line``; its own 0 ms run is the baseline of its delayed
runs). Prints, per run, the recorder's wall time (first sample to complete bag), the real-time
factor (simulated / that wall time), the bytes that crossed the link, whether the bag equals the
in-process run sample for sample, and the 1-minute load average before and after (the machine
may be shared: read the factors with it). ``--no-baseline`` skips the same-host graph run
(default transports, no namespaces).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

from nfodd_bringup.bag import read_bag
from nfodd_bringup.graph import GraphError, run_graph
from nfodd_bringup.inprocess import run_inprocess
from nfodd_bringup.scenarios import load_scenario
from nfodd_common import topics as T

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
from netns_pair import DelayLinePair, NetnsPair, cannot_make  # noqa: E402  tests/netns_pair.py

HOST_A = ("plant_sim", "ldv_sensors")
HOST_B = ("adaptive_modeler", "inverse_controller", "recorder")


def equal(bag_dir: Path, ref) -> bool:
    data = read_bag(bag_dir)
    return all(np.array_equal(data.float64[t], ref.signals[t]) for t in T.PER_SAMPLE_TOPICS)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default="flying-height-1650")
    ap.add_argument("--duration", type=float, default=1.0, help="simulated seconds per run")
    ap.add_argument("--delays", default="0,0.2,1", help="one-way link delays, ms, comma-separated")
    ap.add_argument("--domain", type=int, default=171)
    ap.add_argument("--no-baseline", action="store_true", help="skip the same-host graph run")
    ap.add_argument("--link", choices=("auto", "netem", "delay-line"), default="auto",
                    help="how the delays are made: tc netem on the veth pair, or the user-space "
                         "delay line (auto: netem where the kernel has it)")
    a = ap.parse_args(argv)
    why = cannot_make()
    if why:
        print(f"bench_two_hosts: {why}", file=sys.stderr)
        return 2
    try:
        delays = [float(d) for d in a.delays.split(",")]
    except ValueError:
        print(f"bench_two_hosts: --delays wants numbers in ms, got {a.delays!r}", file=sys.stderr)
        return 2
    scn = load_scenario(a.scenario, seed=3, duration_s=a.duration)
    ref = run_inprocess(scn)
    print(f"scenario {scn.name}, {a.duration:g} s simulated; {os.cpu_count()} CPUs")
    print(f"  in-process           : {ref.wall_s:7.2f} s wall  real-time factor "
          f"{ref.real_time_factor:6.2f}")

    def report(label: str, res, sent, load0: float) -> None:
        link = f"{sent / 1e6:6.1f} MB over the link" if sent is not None else " " * 22
        print(f"  {label:<21}: {res.wall_s:7.2f} s wall  real-time factor "
              f"{a.duration / res.wall_s:6.3f}  {link}  equal to in-process: "
              f"{'yes' if equal(res.bag_dir, ref) else 'NO'}  load {load0:.1f}"
              f"->{os.getloadavg()[0]:.1f}", flush=True)

    try:
        if not a.no_baseline:
            with tempfile.TemporaryDirectory(prefix="nfodd-bench-") as d:
                load0 = os.getloadavg()[0]
                res = run_graph(scn, Path(d), domain_id=a.domain)
                report("one host (SHM+UDP)", res, None, load0)

        def two_hosts(pair, label: str) -> None:
            wrap = {name: pair.node_prefix(pair.a) for name in HOST_A}
            wrap.update({name: pair.node_prefix(pair.b) for name in HOST_B})
            with tempfile.TemporaryDirectory(prefix="nfodd-bench-") as d:
                load0 = os.getloadavg()[0]
                sent0 = pair.link_bytes()
                res = run_graph(scn, Path(d), domain_id=a.domain, wrap=wrap)
                report(label, res, pair.link_bytes() - sent0, load0)

        with NetnsPair() as pair:
            link = a.link
            if link == "auto":
                link = "netem" if pair.netem_available() else "delay-line"
                if link == "delay-line":
                    print("  (this kernel has no tc netem (sch_netem): the delays are put on "
                          "by tests/delay_line.py, a user-space copy between TUN devices)")
            two_hosts(pair, "veth, 0 ms")
            if link == "netem":
                for delay in [d for d in delays if d > 0]:
                    pair.set_delay(delay)
                    two_hosts(pair, f"veth, netem {delay:g} ms")
        if link == "delay-line":
            for delay in delays:
                with DelayLinePair(delay) as pair:
                    two_hosts(pair, f"delay line, {delay:g} ms")
    except GraphError as exc:
        print(f"bench_two_hosts: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
