#!/usr/bin/env python3
"""
Re-measure the regression bars (tests/data/regression_bars.yaml) and rewrite them on purpose.

    source scripts/env.sh
    python scripts/pin_regression_bars.py --check         # measure, compare, change nothing
    python scripts/pin_regression_bars.py                 # measure and rewrite the file
    python scripts/pin_regression_bars.py --scenarios tracking flying-height-800

Each bar is one in-process run of a shipped scenario on a fixed seed (tests/regression_bars.py
lists the scenarios, seeds, metrics and tolerances); a run takes well under a second of CPU.
Rewriting prints every metric's old and new value; commit the file with the reason the numbers
moved (the change that improved them). ``--check`` exits 1 when a bar fails, as the test does.
"""

from __future__ import annotations

import argparse
import datetime
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

import regression_bars as rb  # noqa: E402

HEADER = """\
# Regression bars: the README's headline numbers of every shipped scenario on fixed seeds.
#
# Each entry is one in-process run (`load_scenario(name, seed=seed)`, `run_inprocess`,
# `compute_metrics(scn.metrics_spec(), ...)`); tests/test_regression_bars.py re-runs it and fails
# when a metric moved by more than its tolerance (below). The paper's bars are acceptance bars
# in tests/test_paper_results.py; these catch a change that keeps the paper's bars but loses
# what the project reaches (e.g. the filtered-x regressor fed the raw command).
#
# Update on purpose, never to make a test pass: when a change is meant to move these numbers,
# run `python scripts/pin_regression_bars.py` (after `source scripts/env.sh`), read the old/new
# values it prints, and commit this file with the reason in the commit message. A null is a
# run that did not converge (NaN).
#
# tolerances: how far a metric may move (either way) before its bar fails. They are as tight as
# the runs allow: the metrics are the same to the last bit with OpenBLAS's Haswell kernels
# (OPENBLAS_CORETYPE=Haswell) as with the machine's own (the per-sample loop is compiled
# numba code, no BLAS), so they only need to absorb changes that are not regressions; the
# filtered-x mutant (benchmarks/mutation_check.py) moves flying-height-1650's p-p after by
# several nm and fails them. Widen one only with the reason in the commit.
"""


def _one(case):
    scenario, seed = case
    return scenario, seed, rb.measure(scenario, seed)


def _fmt(x) -> str:
    return "null" if x is None else f"{x:.4f}"


def _commit() -> str:
    try:
        rev = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
                             capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "--", "src"],
                               capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return rev + (" with uncommitted src/ changes" if dirty else "")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0].strip(),
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--check", action="store_true",
                    help="measure and compare with the file; write nothing; exit 1 on a failure")
    ap.add_argument("--scenarios", nargs="+", choices=sorted(rb.SEEDS), metavar="NAME",
                    help="only these scenarios (the others keep their pinned values)")
    ap.add_argument("--workers", type=int, default=1, help="runs in parallel (default 1)")
    args = ap.parse_args(argv)
    if args.workers < 1:
        print("pin_regression_bars: --workers must be at least 1", file=sys.stderr)
        return 2

    old = rb.load() if rb.BARS_FILE.exists() else {"bars": {}}
    tolerances = dict(rb.DEFAULT_TOLERANCES)
    tolerances.update(old.get("tolerances") or {})
    names = args.scenarios or sorted(rb.SEEDS)
    todo = [(s, seed) for s in names for seed in rb.SEEDS[s]]
    t0 = time.perf_counter()
    if args.workers == 1:
        results = [_one(c) for c in todo]
    else:
        with ProcessPoolExecutor(args.workers) as ex:
            results = list(ex.map(_one, todo))
    failed = 0
    new_bars = {s: dict(v) for s, v in old.get("bars", {}).items() if s in rb.SEEDS}
    for scenario, seed, got in results:
        pinned = old.get("bars", {}).get(scenario, {}).get(seed)
        bad = rb.compare(pinned, got, tolerances) if pinned else []
        failed += bool(bad) or not pinned
        moved = {b.split(":")[0] for b in bad}
        print(f"{scenario} seed {seed}: "
              f"{'new' if not pinned else 'ok' if not bad else 'MOVED'}")
        for key, v in got.items():
            was = (pinned or {}).get(key)
            mark = "  <-" if not pinned or key in moved else ""
            print(f"    {key:32s} {_fmt(was):>12s} -> {_fmt(v):>12s}{mark}")
        new_bars.setdefault(scenario, {})[seed] = {
            k: (None if v is None else round(v, 4)) for k, v in got.items()}
    print(f"{len(results)} runs in {time.perf_counter() - t0:.1f} s; "
          f"{failed} outside their tolerance or not pinned before")
    if args.check:
        return 1 if failed else 0
    doc = {"measured": {"date": datetime.date.today().isoformat(), "commit": _commit(),
                        "command": "python scripts/pin_regression_bars.py"},
           "tolerances": {k: tolerances[k] for keys in rb.METRICS.values() for k in keys},
           "bars": {s: dict(sorted(new_bars[s].items())) for s in sorted(new_bars)}}
    import yaml
    rb.BARS_FILE.parent.mkdir(parents=True, exist_ok=True)
    rb.BARS_FILE.write_text(HEADER + yaml.safe_dump(doc, sort_keys=False, width=100))
    print(f"wrote {rb.BARS_FILE.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
