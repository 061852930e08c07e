"""CPU cost of one std_msgs/Float64 hop between two rclpy processes, and the ceiling it puts
on the real-time factor of the node graph.

    source scripts/env.sh && python benchmarks/bench_dds_hop.py [--rate 5000] [--burst 5]
        [--messages 20000] [--domain 173]

A publisher process publishes ``--messages`` raw Float64 messages on the graph's per-sample
QoS, paced at ``--rate`` messages per second in bursts of ``--burst`` (the node graph at 0.5x
real time publishes each per-sample topic at 5000 msg/s); a subscriber process takes them
with the EventsExecutor, as the nodes do. Each side reports its CPU time (user + system, all
threads: the DDS threads included) per message. The graph moves, per 100 us sample,
len(PER_SAMPLE_TOPICS) publications and one delivery per (topic, subscriber) pair of
EXPECTED_SUBSCRIBERS; at the measured costs that many messages need at least
``pubs x pub_cost + deliveries x take_cost`` of CPU per sample, which on ``os.cpu_count()``
cores bounds the real-time factor from above (before any computation and before the extra
cost of publishers with several subscribers).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time


def _child(role: str, n: int, rate: float, burst: int) -> None:
    import rclpy
    from std_msgs.msg import Float64

    from nfodd_common.cdr import encode_float64
    from nfodd_ros.qos import SAMPLE_QOS
    rclpy.init()
    node = rclpy.create_node(f"hop_{role}")
    topic = "/nfodd_bench/hop"
    if role == "pub":
        pub = node.create_publisher(Float64, topic, SAMPLE_QOS)
        while pub.get_subscription_count() == 0:
            time.sleep(0.05)
        time.sleep(0.5)
        period = burst / rate
        c0, t0 = time.process_time(), time.monotonic()
        for k in range(n):
            pub.publish(encode_float64(float(k)))
            if (k + 1) % burst == 0:
                rest = t0 + (k + 1) // burst * period - time.monotonic()
                if rest > 0:
                    time.sleep(rest)
        cpu, wall = time.process_time() - c0, time.monotonic() - t0
        time.sleep(1.0)  # let the subscriber drain before the writer goes away
    else:
        from rclpy.experimental import EventsExecutor
        got = {"n": 0}
        mark = {}

        def cb(_data) -> None:
            if got["n"] == 0:
                mark["c0"], mark["t0"] = time.process_time(), time.monotonic()
            got["n"] += 1

        node.create_subscription(Float64, topic, cb, SAMPLE_QOS, raw=True)
        ex = EventsExecutor()
        ex.add_node(node)
        deadline = time.monotonic() + 60 + n / rate
        while got["n"] < n and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.5)
        if got["n"] < n:
            print(json.dumps({"error": f"received {got['n']} of {n} messages"}), flush=True)
            return
        cpu, wall = time.process_time() - mark["c0"], time.monotonic() - mark["t0"]
    print(json.dumps({"cpu_us_per_msg": cpu * 1e6 / n, "msg_per_s": n / wall}), flush=True)
    node.destroy_node()
    rclpy.shutdown()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rate", type=float, default=5000.0,
                    help="messages per second (default 5000)")
    ap.add_argument("--burst", type=int, default=5,
                    help="messages published back to back (default 5)")
    ap.add_argument("--messages", type=int, default=10000,
                    help="messages to send (<= the per-sample QoS depth, 10000)")
    ap.add_argument("--domain", type=int, default=173, help="ROS_DOMAIN_ID of the two processes")
    ap.add_argument("--child", choices=("pub", "sub"), help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    from nfodd_common import topics as T
    from nfodd_ros.qos import SAMPLE_QOS_DEPTH
    if a.child:
        _child(a.child, a.messages, a.rate, a.burst)
        return 0
    if not 1 <= a.messages <= SAMPLE_QOS_DEPTH:
        ap.error(f"--messages must be 1..{SAMPLE_QOS_DEPTH} (the per-sample QoS depth)")
    if a.rate <= 0 or a.burst < 1:
        ap.error("--rate must be > 0 and --burst >= 1")
    env = dict(os.environ, ROS_DOMAIN_ID=str(a.domain))
    args = [sys.executable, __file__, "--messages", str(a.messages), "--rate", str(a.rate),
            "--burst", str(a.burst), "--child"]
    sub = subprocess.Popen(args + ["sub"], env=env, stdout=subprocess.PIPE, text=True)
    time.sleep(1.0)
    pub = subprocess.run(args + ["pub"], env=env, stdout=subprocess.PIPE, text=True, timeout=600)
    sub_out, _ = sub.communicate(timeout=120)
    try:
        p = json.loads(pub.stdout.strip().splitlines()[-1])
        s = json.loads(sub_out.strip().splitlines()[-1])
    except (IndexError, ValueError):
        print(f"benchmark failed: publisher said {pub.stdout!r}, subscriber said {sub_out!r}",
              file=sys.stderr)
        return 1
    if "error" in s:
        print(f"benchmark failed: subscriber {s['error']}", file=sys.stderr)
        return 1
    pubs = len(T.PER_SAMPLE_TOPICS)
    deliveries = sum(len(T.EXPECTED_SUBSCRIBERS[t]) for t in T.PER_SAMPLE_TOPICS)
    floor_us = pubs * p["cpu_us_per_msg"] + deliveries * s["cpu_us_per_msg"]
    cores = os.cpu_count() or 1
    print(f"one Float64 hop between processes at {a.rate:g} msg/s in bursts of {a.burst}:")
    print(f"  publish : {p['cpu_us_per_msg']:6.1f} us CPU per message "
          f"({p['msg_per_s']:.0f} msg/s)")
    print(f"  take    : {s['cpu_us_per_msg']:6.1f} us CPU per message (EventsExecutor, raw)")
    print(f"node graph: {pubs} publications + {deliveries} deliveries per sample need "
          f">= {floor_us:.0f} us CPU "
          f"per sample; on {cores} cores that caps the real-time factor at "
          f"{cores * 100.0 / floor_us:.2f}x (before any computation)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
