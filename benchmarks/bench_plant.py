#!/usr/bin/env python3
"""Micro-benchmark: PlantSim.step microseconds per sample (not a test).

    PYTHONPATH=src/nfodd_common:src/nfodd_plant_sim python benchmarks/bench_plant.py [samples]
"""

import sys
import time

from nfodd_plant_sim.plant import PlantSim, plant_config_from_mapping


def bench(overrides, n):
    sim = PlantSim(plant_config_from_mapping(overrides), seed=0)
    step = sim.step
    for _ in range(2000):  # warm-up
        step(0.0)
    t0 = time.perf_counter()
    for k in range(n):
        step(100.0 if k & 64 else 0.0)
    return (time.perf_counter() - t0) / n * 1e6


def main():
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 50000
    for label, ov in (("default (closed loop, corrected C_p, spin-up)", {}),
                      ("full speed, flying", {"spinup_profile": "none"}),
                      ("open head loop", {"head_loop": "open"}),
                      ("bench (no air bearing)", {"air_bearing_enabled": False})):
        print("%-48s %6.2f us/sample" % (label, bench(ov, n)))


if __name__ == "__main__":
    main()
