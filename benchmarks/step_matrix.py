"""Setpoint step matrix: every ordered pair of setpoints, settling and overshoot per step.

    ./nfodd shell -c 'python benchmarks/step_matrix.py --seeds 1-20'
    python benchmarks/step_matrix.py [--scenario NAME] [--seeds 1-20] [--segment S]
                                     [--levels 150,300,900,1650,2200,3000] [--workers 2]
                                     [--json FILE] [--backend inprocess]

One in-process run per seed flies a closed walk through the levels that takes every ordered
pair once (an Eulerian circuit of the complete directed graph: 30 steps for 6 levels), one
step every ``--segment`` seconds from 7 s, as the scenario's ``setpoint_schedule`` (the
scenario's own schedule is replaced). Each step is measured against its own setpoint
(:func:`nfodd_bringup.steps.step_metrics`: settling = the one-revolution mean within 5 % of
the step and staying there; overshoot beyond the new setpoint in % of the step). Per run it
also counts the controller guard's actions, the supervisor's transitions and the contact
samples after take-off. Printed: the distributions (p5 / p50 / p95 / worst) over every step
of every seed, the worst pairs and each failed target with its seed and pair.

Targets (the issue's): settling <= 1 s, overshoot <= 10 %, no guard action (the AIC on
throughout), no contact after take-off, every step accepted.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from concurrent.futures import ProcessPoolExecutor

import numpy as np

LEVELS_NM = (150.0, 300.0, 900.0, 1650.0, 2200.0, 3000.0)
FIRST_STEP_S = 7.0
SETTLE_MAX_S = 1.0
OVERSHOOT_MAX_PCT = 10.0


def euler_walk(levels, start):
    """A closed walk from ``start`` through every ordered pair of ``levels`` once (Hierholzer)."""
    out = {a: [b for b in levels if b != a] for a in levels}
    stack, walk = [start], []
    while stack:
        v = stack[-1]
        if out[v]:
            stack.append(out[v].pop(0))
        else:
            walk.append(stack.pop())
    return walk[::-1]


def parse_seeds(text):
    seeds = []
    for part in text.split(","):
        a, _, b = part.partition("-")
        seeds.extend(range(int(a), int(b or a) + 1))
    return seeds


def run_seed(args):
    scenario, seed, segment_s, levels, overrides = args
    from nfodd_bringup.inprocess import run_inprocess
    from nfodd_bringup.metrics import supervisor_metrics
    from nfodd_bringup.scenarios import load_scenario
    from nfodd_bringup.steps import step_metrics
    from nfodd_common import topics as T

    scn = load_scenario(scenario, seed=seed)
    ctrl = scn.params.setdefault("inverse_controller", {})
    for node, values in overrides.items():
        scn.params.setdefault(node, {}).update(values)
    start = float(ctrl.get("setpoint_nm", 1650.0))
    walk = euler_walk(list(levels), start)
    sched = [[FIRST_STEP_S + i * segment_s, v] for i, v in enumerate(walk[1:])]
    ctrl["setpoint_schedule"] = [x for pair in sched for x in pair]
    scn.duration_s = FIRST_STEP_S + len(sched) * segment_s
    res = run_inprocess(scn)
    fh = res.signals[T.LDV_FLYING_HEIGHT_NM]  # the measured one, as nfodd analyse reads it
    accepted = [(k, v) for k, v, _ in res.events[T.ACCEPTED_SETPOINT]]
    steps = step_metrics(fh, accepted)
    return {"seed": seed, "steps": steps, "scheduled": len(sched),
            "accepted": len(accepted) - 1,
            "guard_events": [list(e) for e in res.stats["controller_guard_events"]],
            "modeler_guard_events": [list(e) for e in res.stats["modeler_guard_events"]],
            "supervisor_transitions": [t["to"] + " at " + f"{t['t_s']:g} s: " + t["reason"]
                                       for t in res.stats["supervisor"]["transitions"]],
            "refused": [list(x) for x in res.stats["refused_setpoints"]],
            "contact_after_takeoff": supervisor_metrics(
                res.signals[T.PLANT_SUPERVISOR_STATE], res.signals[T.PLANT_FLYING_HEIGHT_NM])[
                    "contact_samples_after_takeoff"]}


def pct(x, q):
    return float(np.percentile(x, q)) if len(x) else math.nan


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default="setpoint-steps",
                    help="scenario (name or .yaml); its setpoint_schedule is replaced")
    ap.add_argument("--seeds", default="1-20", help="e.g. 1-20 or 1000-1019 or 1,5,9")
    ap.add_argument("--segment", type=float, default=1.2, help="seconds between steps")
    ap.add_argument("--levels", default=",".join(f"{v:g}" for v in LEVELS_NM))
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--set", action="append", default=[], metavar="NODE.NAME=VALUE",
                    help="a parameter override, e.g. inverse_controller.setpoint_rate_nm_per_s=1e4")
    ap.add_argument("--json", help="write every step of every seed here")
    a = ap.parse_args(argv)
    levels = [float(v) for v in a.levels.split(",")]
    overrides: dict = {}
    for item in a.set:
        key, _, val = item.partition("=")
        node, _, name = key.partition(".")
        overrides.setdefault(node, {})[name] = json.loads(val)
    seeds = parse_seeds(a.seeds)
    jobs = [(a.scenario, s, a.segment, levels, overrides) for s in seeds]
    with ProcessPoolExecutor(max_workers=a.workers) as ex:
        runs = list(ex.map(run_seed, jobs))
    steps = [(r["seed"], s) for r in runs for s in r["steps"]]
    settle = np.array([s["settling_time_s"] for _, s in steps], dtype=float)
    over = np.array([s["overshoot_pct"] for _, s in steps], dtype=float)
    n_not = int(np.count_nonzero(~np.isfinite(settle)))
    fin = settle[np.isfinite(settle)]
    print(f"{a.scenario}: seeds {a.seeds} ({len(seeds)}), levels {a.levels} nm, a step every "
          f"{a.segment:g} s: {len(steps)} steps measured of "
          f"{sum(r['scheduled'] for r in runs)} scheduled, "
          f"{sum(r['accepted'] for r in runs)} accepted")
    print(f"settling s:  p5 {pct(fin, 5):.3f}  p50 {pct(fin, 50):.3f}  p95 {pct(fin, 95):.3f}  "
          f"worst {np.max(fin) if fin.size else math.nan:.3f}  not settled {n_not}")
    print(f"overshoot %: p5 {pct(over, 5):.2f}  p50 {pct(over, 50):.2f}  p95 {pct(over, 95):.2f}"
          f"  worst {np.nanmax(over) if over.size else math.nan:.2f}")
    by_pair: dict = {}
    for seed, s in steps:
        by_pair.setdefault((s["from_nm"], s["to_nm"]), []).append(s)
    worst = sorted(by_pair.items(), key=lambda kv: -max(
        (x["settling_time_s"] if math.isfinite(x["settling_time_s"]) else 99.0) for x in kv[1]))
    print("slowest pairs (worst settling over the seeds):")
    for (f, t), ss in worst[:5]:
        st = [x["settling_time_s"] for x in ss]
        print(f"  {f:g} -> {t:g} nm: worst {max(v if math.isfinite(v) else 99 for v in st):.3f}"
              f" s, p50 {np.nanmedian(st):.3f} s, overshoot worst "
              f"{max(x['overshoot_pct'] for x in ss):.2f} %")
    fails = []
    for r in runs:
        if r["accepted"] != r["scheduled"]:
            fails.append(f"seed {r['seed']}: {r['scheduled'] - r['accepted']} steps refused, "
                         f"the first: {r['refused'][0] if r['refused'] else '?'}")
        if r["guard_events"]:
            fails.append(f"seed {r['seed']}: guard {r['guard_events'][0]}")
        if r["contact_after_takeoff"]:
            fails.append(f"seed {r['seed']}: {r['contact_after_takeoff']} contact samples")
        if r["supervisor_transitions"]:
            fails.append(f"seed {r['seed']}: supervisor {r['supervisor_transitions'][0]}")
        for s in r["steps"]:
            bad = []
            if not (s["settling_time_s"] <= SETTLE_MAX_S):
                bad.append(f"settling {s['settling_time_s']}")
            if not (s["overshoot_pct"] <= OVERSHOOT_MAX_PCT):
                bad.append(f"overshoot {s['overshoot_pct']:.1f} %")
            if bad:
                fails.append(f"seed {r['seed']}: {s['from_nm']:g} -> {s['to_nm']:g} nm at "
                             f"{s['t_s']:g} s: {', '.join(bad)}")
    print(f"targets missed: {len(fails)}")
    for f in fails[:40]:
        print("  " + f)
    if a.json:
        from nfodd_bringup.metrics import json_safe
        with open(a.json, "w") as fh:
            json.dump(json_safe(runs), fh, indent=1)
    return 1 if fails else 0


if __name__ == "__main__":
    sys.exit(main())
