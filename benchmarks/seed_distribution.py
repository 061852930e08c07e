"""Seed distribution of the shipped scenarios' results (in-process), against the issue-11 bars.

Runs every (scenario, seed) pair with ``run_inprocess`` + ``compute_metrics`` in at most
``--workers`` processes and prints, per metric, p5 / p50 / p95 / worst over the seeds and the
share of seeds meeting its bar. A benchmark, not a test (it takes minutes):

    source scripts/env.sh
    python benchmarks/seed_distribution.py --seeds 1-50
    python benchmarks/seed_distribution.py --scenarios flying-height-800 --seeds 11-20 \\
        --set inverse_controller.harmonic_orders=0 --rows rows.json

Metrics computed here (not by ``metrics.py``):

* ``settle_s`` (flying height): the LDV flying height is averaged over consecutive 0.05 s
  windows from control start; settle_s is the start of the first window from which every later
  window's mean lies within 20 nm of the setpoint, minus control start (inf if the last window
  misses). ``settle_s <= 1`` is "converged within 1 s of switch-on".
* ``contact_after_takeoff`` (flying height): samples with true flying height <= 0 after the
  first 0.5 s (take-off is at ~0.26 s).
* ``tracking_peak_late_nm`` (tracking): max abs(system error) from control start + 1 s to the
  end; the tracking scenario is run for ``--tracking-duration`` s (default 4) so that window
  exists (the shipped 3 s file ends 1 s after switch-on). The fig. 10 window 2.45-2.5 s is the
  same in either duration.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import time

import numpy as np
import yaml

from nfodd_bringup.inprocess import run_inprocess
from nfodd_bringup.metrics import compute_metrics
from nfodd_bringup.scenarios import SCENARIOS, load_scenario
from nfodd_common import constants as C
from nfodd_common import topics as T

SETTLE_WINDOW_S = 0.05
SETTLE_BAND_NM = 20.0
TAKEOFF_S = 0.5

# metric -> (scenario kind, bar description, predicate, required share of seeds)
BARS = {
    "fh_mean_error_after_nm": ("fh", "|.| <= 20 nm", lambda v: abs(v) <= 20.0, 1.0),
    "fh_variation_reduction_pct": ("fh", ">= 80 %", lambda v: v >= 80.0, 1.0),
    "settle_s": ("fh", "<= 1 s", lambda v: v <= 1.0, 0.95),
    "contact_after_takeoff": ("fh", "== 0", lambda v: v == 0, 1.0),
    "convergence_time_s": ("fh", "(metrics.py, info)", None, None),
    "drive_limited_samples": ("all", "(info)", None, None),
    "tracking_error_peak_nm": ("tracking", "<= 50 nm", lambda v: v <= 50.0, 0.95),
    "tracking_peak_late_nm": ("tracking", "<= 20 nm", lambda v: v <= 20.0, 1.0),
    "tracking_error_rms_nm": ("tracking", "(info)", None, None),
    "hysteresis_width_open_pct": ("hyst", "(info)", None, None),
    "hysteresis_width_aic_pct": ("hyst", "(info)", None, None),
    "hysteresis_reduction_pct": ("hyst", ">= 90 % (50 um)", lambda v: v >= 90.0, 1.0),
}


def kind(name: str) -> str:
    if name.startswith("flying-height"):
        return "fh"
    if name.startswith("hysteresis"):
        return "hyst"
    return name


def settle_time_s(fh: np.ndarray, control_start_s: float, setpoint_nm: float) -> float:
    """First 0.05 s window start (after control start) from which every window mean is in band."""
    w = int(round(SETTLE_WINDOW_S / C.SAMPLE_PERIOD_S))
    k0 = int(round(control_start_s / C.SAMPLE_PERIOD_S))
    n = (fh.size - k0) // w
    if n <= 0:
        return math.nan
    means = fh[k0:k0 + n * w].reshape(n, w).mean(axis=1)
    bad = np.flatnonzero(np.abs(means - setpoint_nm) > SETTLE_BAND_NM)
    if bad.size == 0:
        return 0.0
    if bad[-1] == n - 1:
        return math.inf
    return (bad[-1] + 1) * SETTLE_WINDOW_S


def parse_value(text: str):
    return yaml.safe_load(text)


def run_one(job):
    name, seed, duration, overrides = job
    scn = load_scenario(name, seed=seed, duration_s=duration)
    for key, value in overrides:
        node, param = key.split(".", 1)
        scn.params.setdefault(node, {})[param] = value
    spec = scn.metrics_spec()
    t0 = time.perf_counter()
    r = run_inprocess(scn)
    m = compute_metrics(spec, r.signals)
    row = {"scenario": name, "seed": seed, "wall_s": time.perf_counter() - t0,
           "drive_limited_samples": r.stats.get("drive_limited_samples", 0)}
    for key in BARS:
        v = m.get(key)
        if isinstance(v, (int, float)):
            row[key] = float(v)
    if kind(name) == "fh":
        fh = r.signals[T.LDV_FLYING_HEIGHT_NM]
        row["settle_s"] = settle_time_s(fh, spec["control_start_s"], spec["setpoint_nm"])
        true_fh = r.signals[T.PLANT_FLYING_HEIGHT_NM]
        after = true_fh[int(TAKEOFF_S / C.SAMPLE_PERIOD_S):]
        row["contact_after_takeoff"] = int(np.count_nonzero(after <= 0))
        row["fh_mean_error_after_nm"] = m["fh_mean_after_nm"] - spec["setpoint_nm"]
    if name == "tracking":
        es = r.signals[T.AIC_SYSTEM_ERROR_NM]
        k1 = int(round((spec["control_start_s"] + 1.0) / C.SAMPLE_PERIOD_S))
        if es.size > k1:
            row["tracking_peak_late_nm"] = float(np.max(np.abs(es[k1:])))
    return row


def parse_seeds(text: str) -> list:
    seeds = []
    for part in text.split(","):
        if "-" in part:
            a, b = part.split("-")
            seeds.extend(range(int(a), int(b) + 1))
        else:
            seeds.append(int(part))
    return seeds


def fmt(v: float) -> str:
    if isinstance(v, float) and math.isinf(v):
        return "inf"
    return f"{v:.3g}" if abs(v) < 100 else f"{v:.0f}"


def summarise(rows: list) -> str:
    lines = [f"{'scenario':20s} {'metric':28s} {'p5':>7s} {'p50':>7s} {'p95':>7s} {'worst':>7s}"
             f"  {'bar':18s} {'meets':>9s} need"]
    for name in SCENARIOS:
        sub = [r for r in rows if r["scenario"] == name]
        if not sub:
            continue
        for key, (k, bar, ok, need) in BARS.items():
            if k not in (kind(name), "all"):
                continue
            vals = [r[key] for r in sub if key in r and not math.isnan(r[key])]
            if not vals:
                continue
            a = np.array(vals)
            # "worst": the largest magnitude for errors/times, the smallest for reductions
            if "reduction" in key:
                worst = a.min()
            else:
                worst = a[np.argmax(np.abs(a))]
            # 'nearest' picks a seed's value (no interpolation with a never-settled inf)
            p5, p50, p95 = (np.percentile(a, q, method="nearest") for q in (5, 50, 95))
            info_only = name == "hysteresis-5um" and key == "hysteresis_reduction_pct"
            if ok is not None and not info_only:
                good = sum(bool(ok(v)) for v in vals)
                meets = f"{good}/{len(vals)}"
                flag = "ok" if good >= need * len(vals) - 1e-9 else "MISS"
                needs = f"{need:.0%} {flag}"
            else:
                meets, needs = "", ""
            lines.append(f"{name:20s} {key:28s} {fmt(p5):>7s} {fmt(p50):>7s} {fmt(p95):>7s} "
                         f"{fmt(worst):>7s}  {bar:18s} {meets:>9s} {needs}")
        failing = {}
        for key, (k, bar, ok, need) in BARS.items():
            if ok is None or k != kind(name) or (name == "hysteresis-5um"):
                continue
            bad = [r["seed"] for r in sub if key in r and not ok(r[key])]
            if bad:
                failing[key] = bad
        for key, seeds in failing.items():
            lines.append(f"{'':20s}   failing {key}: seeds {seeds}")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", default=",".join(SCENARIOS), help="comma-separated names")
    ap.add_argument("--seeds", default="1-50", help="e.g. 1-50 or 11-20,33")
    ap.add_argument("--workers", type=int, default=2, help="processes (the machine has 2 cores)")
    ap.add_argument("--tracking-duration", type=float, default=4.0,
                    help="tracking run length (s); >= control start + 1 s for the late bar")
    ap.add_argument("--duration", type=float, default=None,
                    help="override every other scenario's length")
    ap.add_argument("--set", action="append", default=[], metavar="NODE.PARAM=VALUE",
                    help="override for every run, e.g. inverse_controller.harmonic_orders=0")
    ap.add_argument("--rows", help="write the per-run rows to this JSON file")
    ap.add_argument("--summarise", metavar="ROWS_JSON",
                    help="only print the table of a saved rows file")
    args = ap.parse_args()
    if args.summarise:
        with open(args.summarise) as f:
            rows = sorted(json.load(f), key=lambda r: (r["scenario"], r["seed"]))
        print(f"{len(rows)} runs from {args.summarise}")
        print(summarise(rows))
        return
    overrides = []
    for item in args.set:
        key, value = item.split("=", 1)
        overrides.append((key, parse_value(value)))
    names = [s for s in args.scenarios.split(",") if s]
    seeds = parse_seeds(args.seeds)
    # seed-major, so an interrupted run has every scenario for its first seeds
    jobs = [(name, seed, args.tracking_duration if name == "tracking" else args.duration,
             overrides) for seed in seeds for name in names]
    t0 = time.perf_counter()
    with mp.Pool(max(1, min(args.workers, 2))) as pool:
        rows = []
        for i, row in enumerate(pool.imap_unordered(run_one, jobs), 1):
            rows.append(row)
            if args.rows:  # as they come, so an interrupted run keeps what it has
                with open(args.rows, "w") as f:
                    json.dump(rows, f, indent=1)
            print(f"\r{i}/{len(jobs)} runs", end="", flush=True)
    print(f"\r{len(jobs)} runs in {time.perf_counter() - t0:.0f} s (seeds {args.seeds}"
          + (f", overrides {args.set}" if args.set else "") + ")")
    rows.sort(key=lambda r: (r["scenario"], r["seed"]))
    print(summarise(rows))
    if args.rows:
        with open(args.rows, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
