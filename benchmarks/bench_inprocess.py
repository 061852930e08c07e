"""In-process loop speed: samples per second of the full loop (plant + sensors + model +
controller), before control and under control, and per stage. A benchmark, not a test: run it
on a quiet machine, and compare two versions in one run, back to back.

    ./nfodd shell -c 'python benchmarks/bench_inprocess.py'   # or, with the env sourced:
    python benchmarks/bench_inprocess.py [--duration S] [--scenario NAME] [--repeat N] [--stages]

The default run (flying-height-1650, 10 s) has 6 s before control and 4 s under control with
the harmonic assist on. The split comes from the runner's progress callback (every 1 % of the
samples), so the script runs unchanged on older checkouts. A 0.01 s run first loads the compiled
kernels (numba cache) so the timed runs measure the loop alone. Figures are medians of --repeat.
``--cpu`` times with the process's CPU clock instead of the wall clock: on a shared, loaded
machine the wall clock also counts the time other processes held the core.
"""

import argparse
import statistics
import time
from collections import deque

from nfodd_bringup.inprocess import build_stages, run_inprocess
from nfodd_bringup.scenarios import load_scenario
from nfodd_common import constants as C


def timed_run(scn, k_split: int, cpu: bool = False):
    """Wall (or CPU) time of one run, split at sample ``k_split`` (progress timestamps)."""
    marks = []
    pc = time.process_time if cpu else time.perf_counter

    def progress(k, n):
        marks.append((k, pc()))

    t0 = pc()
    res = run_inprocess(scn, progress=progress)
    t_end = marks[-1][1]
    t_start = marks[0][1] if marks else t0
    ks, ts = next(((k, t) for k, t in marks if k >= k_split), marks[-1])
    n = res.n_samples
    return {"wall": t_end - t_start, "n": n, "k_split": ks,
            "before": (ts - t_start) / ks if ks > 0 else float("nan"),
            "under": (t_end - ts) / (n - ks) if n > ks else float("nan")}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="flying-height-1650")
    ap.add_argument("--duration", type=float, default=10.0, help="simulated seconds")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--stages", action="store_true", help="also time each stage (one pass)")
    ap.add_argument("--cpu", action="store_true",
                    help="time with the process CPU clock (a loaded machine) instead of wall")
    args = ap.parse_args()
    scn = load_scenario(args.scenario, duration_s=args.duration)
    run_inprocess(load_scenario(args.scenario, duration_s=0.01))  # load the compiled kernels
    ctrl_params = scn.node_params("inverse_controller")
    k_ctrl = C.samples(float(ctrl_params.get("control_start_s", 6.0)))
    runs = [timed_run(scn, k_ctrl, args.cpu) for _ in range(args.repeat)]
    n = runs[0]["n"]
    wall = statistics.median(r["wall"] for r in runs)
    before = statistics.median(r["before"] for r in runs)
    under = statistics.median(r["under"] for r in runs)
    clock = "CPU" if args.cpu else "wall"
    print(f"full loop ({args.scenario}, {args.duration:g} s, median of {args.repeat}, {clock}): "
          f"{n / wall:,.0f} samples/s = {wall / n * 1e6:.1f} us/sample, "
          f"real-time factor {n / wall / C.SAMPLE_RATE_HZ:.2f}")
    print(f"  before control (samples 0-{runs[0]['k_split']}): {before * 1e6:.1f} us/sample, "
          f"real-time factor {1.0 / before / C.SAMPLE_RATE_HZ:.2f}")
    print(f"  under control  (samples {runs[0]['k_split']}-{n}): {under * 1e6:.1f} us/sample, "
          f"real-time factor {1.0 / under / C.SAMPLE_RATE_HZ:.2f}")
    print("  runs (us/sample whole / before / under): " + ", ".join(
        f"{r['wall'] / n * 1e6:.1f}/{r['before'] * 1e6:.1f}/{r['under'] * 1e6:.1f}"
        for r in runs))
    if not args.stages:
        return
    # per stage, on the same inputs (one pass each)
    plant, ldv, modeler, ctrl = build_stages(scn)
    drives = deque(ctrl.initial_drives())
    cost = dict.fromkeys(("plant", "sensors", "modeler", "controller"), 0.0)
    pc = time.process_time if args.cpu else time.perf_counter
    for k in range(n):
        u = drives.popleft()
        t0 = pc(); s = plant.step(u)
        t1 = pc(); dm, sm, _ = ldv.step(s.disk_nm, s.slider_nm); v = ldv.last_validity
        t2 = pc(); modeler.step(u, sm); snap = modeler.pop_snapshot()
        if snap is not None:
            ctrl.queue_model_weights(*snap)
        t3 = pc(); drives.append(ctrl.step(k, dm, sm, s.spindle_index, v)[0])
        t4 = pc()
        cost["plant"] += t1 - t0
        cost["sensors"] += t2 - t1
        cost["modeler"] += t3 - t2
        cost["controller"] += t4 - t3
    for name, c in cost.items():
        print(f"  {name:10s} {c / n * 1e6:6.1f} us/sample")


if __name__ == "__main__":
    main()
