"""Randomised safety audit: random combinations of legal settings, safety layers on.

Each run draws every user setting of the four nodes from its declared range (nfodd_common.params
``param(...)`` metadata, via ``nfodd_bringup.scenarios.node_param_entries``): floats uniform, or
log-uniform when the range spans two decades or more (then 10 % of draws take each end of the
range); integers likewise; booleans and string choices uniform. It runs the combination
in-process (``run_inprocess``) through the AIC's switch-on and records: contact samples after
take-off, the smallest true flying height after take-off, the supervisor's transitions and
retract, the AIC guards' actions, and any exception (a hang is stopped by an alarm and recorded
as one). A benchmark, not a test (a few hundred runs take minutes):

    source scripts/env.sh
    python benchmarks/safety_audit.py --runs 300 --workers 2 --out audit.json
    python benchmarks/safety_audit.py --replay audit.json --index 17     # one run again

Held fixed (they describe the hardware, not a setting; docs/faults.md, "Safety
audit"): the safety layers' switches (``supervisor_enabled``, both ``guard_enabled``: on,
as shipped), the ``faults`` injection parameters, the controller's ``mode`` (the scenario's),
the head loop, PZT hysteresis and air-bearing parameters (calibrated against the paper and the
head's take-off, docs/plant.md). The disk is varied only within what a real drive has (see
:data:`HARDWARE`). The schedule is kept consistent: identification start <= end <= control
start, the run lasting 1-1.5 s past control start.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import time

import numpy as np

from nfodd_bringup.audit import draw_combination, run_case


def summarise(rows: list) -> str:
    n = len(rows)
    ran = [r for r in rows if r["outcome"] in ("ok", "contact")]
    kinds = ("ok", "contact", "exception", "hang")
    lines = [f"{n} combinations: " + ", ".join(
        f"{k} {sum(r['outcome'] == k for r in rows)}" for k in kinds)]
    mins = np.array([r["min_fh_after_takeoff_nm"] for r in ran
                     if r["min_fh_after_takeoff_nm"] is not None])
    if mins.size:
        p1, p5, p50 = np.percentile(mins, [1, 5, 50])
        lines.append(f"min flying height from 0.1 s after take-off: p1 {p1:.0f} nm, "
                     f"p5 {p5:.0f} nm, p50 {p50:.0f} nm, worst {mins.min():.0f} nm")
    if ran:
        retract = sum(r["retract_s"] is not None for r in ran)
        guard = sum(bool(r["controller_guard"] or r["modeler_guard"]) for r in ran)
        contact = sum(r["contact_after_takeoff"] > 0 for r in ran)
        lines.append(f"share with a retract {retract}/{len(ran)} ({100 * retract / len(ran):.1f}"
                     f" %), with a guard action {guard}/{len(ran)} "
                     f"({100 * guard / len(ran):.1f} %), with contact after take-off "
                     f"{contact}/{len(ran)} ({100 * contact / len(ran):.1f} %)")
        own = sum(r["contact_after_takeoff"] > 0 and r.get("zero_drive_touchdown_s") is not None
                  and r["zero_drive_touchdown_s"] == r["first_touchdown_s"] for r in ran)
        if contact:
            lines.append(f"  of the {contact} with contact, {own} touch down at the same sample "
                         "with the drive held at 0 (the drawn disk skids on its own during "
                         "spin-up, before the gap guard arms)")
        lines.append("wall per run: median %.2f s, max %.2f s" % (
            float(np.median([r["wall_s"] for r in ran])), max(r["wall_s"] for r in ran)))
    for r in rows:
        if r["outcome"] != "ok":
            what = (f"{r['contact_after_takeoff']} contact samples, min "
                    f"{r['min_fh_after_takeoff_nm']:.0f} nm, touchdown {r['first_touchdown_s']} s"
                    f" (with the drive at 0: {r.get('zero_drive_touchdown_s')} s)"
                    if r["outcome"] == "contact" else r.get("error", ""))
            lines.append(f"  #{r['index']} {r['scenario']} seed {r['seed']}: {r['outcome']}: "
                         f"{what}")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=300, help="number of combinations")
    ap.add_argument("--first", type=int, default=0, help="index of the first combination")
    ap.add_argument("--workers", type=int, default=2, help="processes")
    ap.add_argument("--timeout", type=float, default=300.0,
                    help="wall-clock budget per run (s): over it the run is a hang")
    ap.add_argument("--out", help="write every run's record as JSON here")
    ap.add_argument("--replay", help="a JSON written by --out: run its --index case again")
    ap.add_argument("--index", type=int, help="with --replay: the case to run")
    a = ap.parse_args()
    if a.replay:
        rows = json.load(open(a.replay))
        case = next(r for r in rows if r["index"] == a.index)
        case = {k: case[k] for k in ("index", "scenario", "seed", "duration_s", "params")}
        print(json.dumps(run_case(case, a.timeout), indent=1, default=str))
        return
    cases = [draw_combination(i) for i in range(a.first, a.first + a.runs)]
    t0 = time.perf_counter()
    with mp.Pool(a.workers) as pool:
        rows = []
        for i, row in enumerate(pool.imap(_run_job, [(c, a.timeout) for c in cases])):
            rows.append(row)
            if row["outcome"] != "ok":
                print(f"#{row['index']}: {row['outcome']} "
                      f"{row.get('error') or row.get('contact_after_takeoff')}", flush=True)
            if (i + 1) % 25 == 0:
                print(f"... {i + 1}/{len(cases)} in {time.perf_counter() - t0:.0f} s",
                      flush=True)
    if a.out:
        with open(a.out, "w") as f:
            json.dump(rows, f, indent=1, default=str)
    print(summarise(rows))
    print(f"total wall {time.perf_counter() - t0:.0f} s")


def _run_job(job):
    case, timeout = job
    return run_case(case, timeout)


if __name__ == "__main__":
    main()
