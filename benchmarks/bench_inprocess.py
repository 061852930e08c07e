"""In-process loop speed: samples per second of the full loop (plant + sensors + model +
controller), per stage and together. A benchmark, not a test: run it on a quiet machine.

    ./nfodd shell -c 'python benchmarks/bench_inprocess.py'   # or, with the env sourced:
    python benchmarks/bench_inprocess.py [--duration S] [--scenario NAME]
"""

import argparse
import time
from collections import deque

from nfodd_bringup.inprocess import build_stages, run_inprocess
from nfodd_bringup.scenarios import load_scenario
from nfodd_common import constants as C


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="flying-height-1650")
    ap.add_argument("--duration", type=float, default=10.0, help="simulated seconds")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    scn = load_scenario(args.scenario, duration_s=args.duration)
    n = C.samples(args.duration)
    best = min(run_inprocess(scn).wall_s for _ in range(args.repeat))
    print(f"full loop ({args.scenario}, {args.duration:g} s, best of {args.repeat}): "
          f"{n / best:,.0f} samples/s = {best / n * 1e6:.1f} us/sample, real-time factor {n / best / 1e4:.2f}")
    # per stage, on the same inputs (one pass each)
    plant, ldv, modeler, ctrl = build_stages(scn)
    drives = deque(ctrl.initial_drives())
    cost = dict.fromkeys(("plant", "sensors", "modeler", "controller"), 0.0)
    pc = time.perf_counter
    for k in range(n):
        u = drives.popleft()
        t0 = pc(); s = plant.step(u)
        t1 = pc(); dm, sm, _ = ldv.step(s.disk_nm, s.slider_nm); ldv.last_validity
        t2 = pc(); modeler.step(u, sm); snap = modeler.pop_snapshot()
        if snap is not None:
            ctrl.queue_model_weights(*snap)
        t3 = pc(); drives.append(ctrl.step(k, dm, sm, s.spindle_index)[0])
        t4 = pc()
        cost["plant"] += t1 - t0
        cost["sensors"] += t2 - t1
        cost["modeler"] += t3 - t2
        cost["controller"] += t4 - t3
    for name, c in cost.items():
        print(f"  {name:10s} {c / n * 1e6:6.1f} us/sample")


if __name__ == "__main__":
    main()
