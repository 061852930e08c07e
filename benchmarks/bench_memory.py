"""
Peak memory and wall time of a long in-process run and of its analysis, against its length.

Runs ``nfodd run SCENARIO --backend inprocess --duration D --no-report`` and then
``nfodd analyse`` of its bag for each D, and prints each one's peak resident memory (the
child's own ``ru_maxrss``, from ``os.wait4``) and wall time, then the slope of both against
the simulated time (least squares): a bounded run has a memory slope near 0 MB per simulated
second and a wall time linear in it.

    python benchmarks/bench_memory.py                       # 10, 60, 600 s
    python benchmarks/bench_memory.py --durations 10 60 --keep /tmp/bags
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def measure(argv) -> tuple:
    """(peak RSS in MB, wall s, exit code) of one command."""
    t0 = time.perf_counter()
    p = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, ru = os.wait4(p.pid, 0)
    wall = time.perf_counter() - t0
    err = p.stderr.read().decode(errors="replace") if p.stderr else ""
    rc = os.waitstatus_to_exitcode(status)
    if rc != 0:
        print(err[-2000:], file=sys.stderr)
    return ru.ru_maxrss / 1024.0, wall, rc


def slope(x, y) -> float:
    return float(np.polyfit(np.asarray(x, float), np.asarray(y, float), 1)[0]) if len(x) > 1 \
        else float("nan")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    ap.add_argument("--scenario", default="flying-height-1650")
    ap.add_argument("--durations", type=float, nargs="+", default=[10.0, 60.0, 600.0])
    ap.add_argument("--keep", metavar="DIR", help="keep the runs in DIR (default: a temp dir)")
    args = ap.parse_args(argv)
    # the installed command (after `source scripts/env.sh`), not the wrapper: its setup check
    # would be timed too
    entry = ROOT / "install" / "nfodd_bringup" / "lib" / "nfodd_bringup" / "nfodd"
    nfodd = str(entry) if entry.exists() else str(ROOT / "nfodd")
    base = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="nfodd-mem-"))
    rows = []
    try:
        for d in args.durations:
            out = base / f"run-{d:g}s"
            shutil.rmtree(out, ignore_errors=True)
            run = measure([nfodd, "run", args.scenario, "--backend", "inprocess", "--duration",
                           f"{d:g}", "--out", str(out), "--no-report"])
            ana = measure([nfodd, "analyse", str(out / "bag"), "--quiet"])
            size = sum(f.stat().st_size for f in (out / "bag").iterdir()) / 1e6 \
                if (out / "bag").is_dir() else float("nan")
            rows.append((d, run, ana, size))
            print(f"{d:7g} s  run: {run[0]:7.0f} MB {run[1]:7.1f} s (rc {run[2]})   "
                  f"analyse: {ana[0]:7.0f} MB {ana[1]:7.1f} s (rc {ana[2]})   "
                  f"bag {size:7.0f} MB", flush=True)
            if not args.keep:
                shutil.rmtree(out, ignore_errors=True)
    finally:
        if not args.keep:
            shutil.rmtree(base, ignore_errors=True)
    d = [r[0] for r in rows]
    print(f"slope: run {slope(d, [r[1][0] for r in rows]):.2f} MB and "
          f"{slope(d, [r[1][1] for r in rows]):.3f} s wall per simulated s; analyse "
          f"{slope(d, [r[2][0] for r in rows]):.2f} MB and "
          f"{slope(d, [r[2][1] for r in rows]):.3f} s wall per simulated s")
    return 0 if all(r[1][2] == 0 and r[2][2] == 0 for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
