#!/usr/bin/env python3
"""
The suite's mutation check: inject realistic one-line bugs into the cores, one at a time, and
say which tests catch each (not part of CI; docs/testing.md gives its last output).

    ./nfodd setup && source scripts/env.sh
    python benchmarks/mutation_check.py                    # every mutant, the fast core tests
    python benchmarks/mutation_check.py --only filtered-x guard-threshold
    python benchmarks/mutation_check.py --list

Each mutant is a one-line replacement in one installed module (:data:`MUTANTS`; the line must
occur exactly once, so a refactor that moves it makes the check say so instead of testing an
unchanged tree). For each one the installed Python packages (``install/*/lib/python*/
site-packages/nfodd_*``) are copied to a scratch directory, the line is replaced there, and
pytest runs the fast core tests and the regression bars (:data:`TESTS`) with the scratch copy
first on ``PYTHONPATH``: the numba kernels compile afresh from the mutated sources (their cache
lives next to the scratch modules; a kernel's cache is checked against its own module only, so
the installed caches must not be used). First the unmutated copy runs the same tests, which
must pass. A mutant is *caught* when at least one test fails; the failing tests are listed.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("nfodd_common", "nfodd_plant_sim", "nfodd_sensors", "nfodd_aic", "nfodd_bringup")

#: the fast core tests (no DDS) and the regression bars
TESTS = [
    "tests/test_aic_guard.py",
    # the cores' unit tests, beside their packages
    "src/nfodd_aic/test/test_nlms.py", "src/nfodd_aic/test/test_training.py",
    "src/nfodd_aic/test/test_controller.py", "src/nfodd_aic/test/test_guard.py",
    "src/nfodd_aic/test/test_modeler.py", "src/nfodd_aic/test/test_preview.py",
    "src/nfodd_plant_sim/test/test_head.py", "src/nfodd_plant_sim/test/test_hysteresis.py",
    "src/nfodd_plant_sim/test/test_disk.py", "src/nfodd_plant_sim/test/test_plant.py",
    "src/nfodd_plant_sim/test/test_supervisor.py", "src/nfodd_sensors/test/test_ldv.py",
    "tests/test_faults_inprocess.py",
    "tests/test_metrics.py", "tests/test_analyse.py", "tests/test_properties.py",
    "tests/test_inprocess_block.py", "tests/test_paper_results.py",
    "tests/test_regression_bars.py",
]


@dataclass(frozen=True)
class Mutant:
    name: str
    what: str
    module: str  # path inside the installed packages
    old: str
    new: str


MUTANTS = [
    Mutant("nlms-step", "NLMS step: mu = alpha / (gamma + 2 X^T X) (half the eq. 41 step)",
           "nfodd_aic/nlms.py", "    den = gamma + energy\n", "    den = gamma + 2.0 * energy\n"),
    Mutant("filtered-x", "filtered-x regressor fed the raw command x instead of P_hat x",
           "nfodd_aic/controller_kernels.py", "        tdl_push(fbuf, fst, xf)\n",
           "        tdl_push(fbuf, fst, x)\n"),
    Mutant("guard-threshold", "guard weight-norm threshold without its floor (ratio x baseline)",
           "nfodd_aic/guard.py",
           "        w_thr = _max(gp[P_W_RATIO] * gs[S_W_BASE], gp[P_W_FLOOR])\n",
           "        w_thr = gp[P_W_RATIO] * gs[S_W_BASE]\n"),
    Mutant("supervisor-debounce", "supervisor gap-guard debounce one sample late (> for >=)",
           "nfodd_plant_sim/supervisor.py",
           "            if self._below >= self.config.guard_debounce_samples:\n",
           "            if self._below > self.config.guard_debounce_samples:\n"),
    Mutant("ldv-validity", "compiled controller sample adapts on LDV-invalid samples",
           "nfodd_aic/controller_kernels.py", "    adapt = drives and valid and g_state == 0.0\n",
           "    adapt = drives and g_state == 0.0\n"),
    Mutant("hysteresis-loop", "PI operator's play: upper threshold twice as wide (v + 2 r)",
           "nfodd_plant_sim/hysteresis.py", "        elif zi > v + r[i]:\n",
           "        elif zi > v + 2.0 * r[i]:\n"),
    Mutant("convergence-metric", "convergence from the first out-of-band window, not the last",
           "nfodd_bringup/metrics.py",
           "    first = 0 if bad.size == 0 else int(bad[-1]) + 1\n",
           "    first = 0 if bad.size == 0 else int(bad[0]) + 1\n"),
    Mutant("setpoint-range", "setpoint range's upper end refused (< for <=)",
           "nfodd_aic/controller.py",
           "        if not (C.SETPOINT_MIN_NM <= h <= C.SETPOINT_MAX_NM):\n",
           "        if not (C.SETPOINT_MIN_NM <= h < C.SETPOINT_MAX_NM):\n"),
]


def installed_packages(install: Path) -> dict:
    """Package name -> its installed directory (colcon's ament_python layout)."""
    found = {}
    for pkg in PACKAGES:
        hits = sorted(install.glob(f"{pkg}/lib/python*/site-packages/{pkg}"))
        if not hits:
            raise SystemExit(f"mutation_check: {pkg} is not installed under {install} "
                             f"(run ./nfodd setup first)")
        found[pkg] = hits[0]
    return found


def scratch_copy(pkgs: dict, dest: Path) -> Path:
    """Copy the installed packages to dest/site (no numba or bytecode caches)."""
    site = dest / "site"
    for pkg, src in pkgs.items():
        shutil.copytree(src, site / pkg,
                        ignore=shutil.ignore_patterns("__pycache__", "*.nbi", "*.nbc", "*.pyc"))
    return site


def apply(site: Path, m: Mutant) -> None:
    f = site / m.module
    text = f.read_text()
    n = text.count(m.old)
    if n != 1:
        raise SystemExit(f"mutation_check: mutant {m.name}: the line {m.old.strip()!r} occurs "
                         f"{n} times in {m.module} (expected once): update MUTANTS")
    f.write_text(text.replace(m.old, m.new))


_FAILED = re.compile(r"^(?:FAILED|ERROR) (\S+)", re.M)
_SUMMARY = re.compile(r"^=* ?(\d+ (?:passed|failed|error).*?) in [0-9.]+s", re.M)


def _env(site: Path) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(site), env.get("PYTHONPATH", "")])
    env.pop("NUMBA_DISABLE_JIT", None)
    return env


def run_tests(site: Path, tests, workdir: Path) -> tuple:
    """Run pytest with ``site`` first on the path; return (failing test ids, summary line)."""
    env = _env(site)
    cmd = [sys.executable, "-m", "pytest", "-q", "-rfE", "-p", "no:cacheprovider",
           "--basetemp", str(workdir / "pytest"), *tests]
    p = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    out = p.stdout + p.stderr
    summary = _SUMMARY.findall(out)
    return sorted(set(_FAILED.findall(out))), (summary[-1] if summary else out[-300:].strip())


def bars_moved(site: Path) -> list:
    """The regression bars' metrics that moved beyond their tolerance (pin script, --check)."""
    p = subprocess.run([sys.executable, str(ROOT / "scripts" / "pin_regression_bars.py"),
                        "--check"], cwd=ROOT, env=_env(site), capture_output=True, text=True)
    out, scn = [], ""
    for line in p.stdout.splitlines():
        if not line.startswith(" "):
            scn = line.split(":")[0]
        elif line.rstrip().endswith("<-"):
            out.append(f"{scn}: {' '.join(line.split()[:-1])}")
    return out


def one(m, pkgs: dict, tmp: Path, tests, show_bars: bool) -> tuple:
    """Copy, mutate (m None: the unmutated copy), run; return (mutant, failed, summary, s, bars)."""
    work = tmp / (m.name if m else "baseline")
    site = scratch_copy(pkgs, work)
    if m is None:
        check_the_copy_is_used(site)
    else:
        apply(site, m)
    t0 = time.perf_counter()
    failed, summary = run_tests(site, tests, work)
    bars = bars_moved(site) if show_bars and m is not None else []
    dt = time.perf_counter() - t0
    shutil.rmtree(work, ignore_errors=True)
    return m, failed, summary, dt, bars


def report(m, failed, summary, dt, bars) -> None:
    label = m.name if m else "(no mutant)"
    if m is None:
        status = "ok" if not failed else "BASELINE FAILS"
    else:
        status = "caught" if failed else "MISSED"
    print(f"{label:22s} {status:8s} {dt:6.0f} s  {summary}", flush=True)
    for t in failed:
        print(f"{'':24s} {t}", flush=True)
    for b in bars:
        print(f"{'':24s} bar moved: {b}", flush=True)


def check_the_copy_is_used(site: Path) -> None:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(site), env.get("PYTHONPATH", "")])
    got = subprocess.run([sys.executable, "-c", "import nfodd_aic.controller as c; "
                          "print(c.__file__)"], env=env, capture_output=True, text=True,
                         cwd=ROOT).stdout.strip()
    if not got.startswith(str(site)):
        raise SystemExit(f"mutation_check: the scratch copy is not imported first ({got})")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0].strip(),
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", nargs="+", metavar="NAME", help="only these mutants (--list)")
    ap.add_argument("--list", action="store_true", help="list the mutants and exit")
    ap.add_argument("--tests", nargs="+", default=TESTS, help="the tests to run (default: "
                    "the fast core tests and the regression bars)")
    ap.add_argument("--skip-baseline", action="store_true",
                    help="do not run the unmutated copy first")
    ap.add_argument("--workers", type=int, default=1,
                    help="mutants checked in parallel after the baseline (default 1)")
    ap.add_argument("--show-bars", action="store_true",
                    help="also print which regression-bar metrics each mutant moves and how "
                    "far (scripts/pin_regression_bars.py --check on the mutated copy)")
    args = ap.parse_args(argv)
    if args.list:
        for m in MUTANTS:
            print(f"{m.name:22s} {m.module:32s} {m.what}")
        return 0
    names = {m.name for m in MUTANTS}
    unknown = sorted(set(args.only or ()) - names)
    if unknown:
        print(f"mutation_check: unknown mutant(s) {', '.join(unknown)} "
              f"(known: {', '.join(sorted(names))})", file=sys.stderr)
        return 2
    todo = [m for m in MUTANTS if not args.only or m.name in args.only]
    pkgs = installed_packages(ROOT / "install")
    rows = []
    with tempfile.TemporaryDirectory(prefix="nfodd-mutants-") as tmp:
        tmp = Path(tmp)
        if not args.skip_baseline:
            res = one(None, pkgs, tmp, args.tests, False)
            report(*res)
            if res[1]:
                print("mutation_check: the unmutated tree fails these tests; fix that first",
                      file=sys.stderr)
                return 1
        with ThreadPoolExecutor(max(1, args.workers)) as ex:
            futs = [ex.submit(one, m, pkgs, tmp, args.tests, args.show_bars) for m in todo]
            for f in futs:
                res = f.result()
                report(*res)
                rows.append((res[0], res[1]))
    mutants = rows
    caught = sum(1 for _, f in mutants if f)
    print(f"{caught}/{len(mutants)} mutants caught")
    return 0 if caught == len(mutants) else 1


if __name__ == "__main__":
    sys.exit(main())
