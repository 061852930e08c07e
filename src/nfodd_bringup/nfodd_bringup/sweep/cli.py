# Copyright 2026 nfodd maintainers
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

"""``nfodd sweep``: its options, help and exit codes (registered by ``nfodd_bringup.cli``)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .execute import run_sweep
from .journal import TABLE_CSV, TABLE_PARQUET
from .plan import SweepError, parse_seeds
from .summary import format_summary

HELP = """\
Run the in-process simulation for every seed x every combination of --set values, as tasks on a
Dask cluster, and collect one row per run (parameters, seed, status, error, wall time and every
metric of `nfodd run`) in DIR/runs.parquet and DIR/runs.csv; then a summary (p5/p50/p95/worst per
metric, share of runs meeting each of the paper's bars) in DIR/summary.txt and .json, plots and
DIR/index.html. Runs that raise are 'failed' rows, runs with non-finite signals or metrics or
contact after take-off are 'diverged' rows, runs whose AIC switched itself off 'degraded' rows;
none of them stops the sweep.
"""

EPILOG = """\
parameters: --set NODE.PARAM=V1,V2,... or --set PARAM=V1,... (a name declared by exactly one
  node: plant_sim, ldv_sensors, adaptive_modeler, inverse_controller); values are YAML scalars
  (0.05, 6, true, prbs) and are checked against the parameter's type and range before anything
  runs. Several --set options sweep their cartesian product; a single value just sets it.
cluster: by default a LocalCluster on this machine, --workers processes (default: the CPU
  count), one thread each. --scheduler tcp://HOST:8786 uses a running cluster instead, e.g.
    dask scheduler                                    (on one host)
    dask worker tcp://HOST:8786 --nthreads 1 --nworkers N   (on each host)
  with the workers started in the nfodd environment (source scripts/env.sh, same install), and
  DIR on a file system that the workers see if --bags is given.
resume: Ctrl-C (or SIGTERM) shuts the cluster down and keeps the table; re-running the same
  command with the same --out skips every run already there (key: the fully resolved scenario,
  i.e. scenario + parameters + seed + duration; column run_id). --retry-failed redoes failed runs.
paper bars: nfodd_bringup.sweep.PAPER_BARS.
example: nfodd sweep flying-height-1650 --seeds 1-50 \\
           --set inverse_controller.controller_alpha=0.002,0.004,0.008 --workers 2 --out sw/alpha
"""


def add_parser(sub) -> argparse.ArgumentParser:
    """Register ``nfodd sweep`` on the CLI's subparsers."""
    s = sub.add_parser("sweep", help="Monte Carlo / parameter sweeps of the in-process runner on "
                                     "Dask (see: nfodd sweep --help)",
                       description=HELP, epilog=EPILOG,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    s.add_argument("scenario", help="a scenario name (nfodd scenarios) or a parameter .yaml file")
    s.add_argument("--seeds", default=None, metavar="LIST",
                   help="seeds: 1-50, 7, or 1,3,10-12 (default: the scenario file's seed)")
    s.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=V1,V2,...",
                   help="sweep a node parameter over these values (repeatable; see below)")
    s.add_argument("--duration", type=float, metavar="S",
                   help="simulated seconds per run (default: the scenario's)")
    g = s.add_mutually_exclusive_group()
    g.add_argument("--workers", type=int, metavar="N",
                   help="local cluster: N worker processes (default: the CPU count)")
    g.add_argument("--scheduler", metavar="ADDRESS",
                   help="use the running Dask scheduler at ADDRESS (tcp://host:port)")
    s.add_argument("--out", required=True, metavar="DIR",
                   help="output directory; re-using it resumes the sweep")
    s.add_argument("--bags", action="store_true",
                   help="also write each run's bag to DIR/bags/<run-id>/")
    s.add_argument("--retry-failed", action="store_true",
                   help="on resume, run the failed runs again (default: keep their rows)")
    s.add_argument("--no-report", action="store_true",
                   help="table and summary only, no plots/HTML")
    s.add_argument("--dashboard", nargs="?", const=":8787", default=None, metavar="ADDRESS",
                   help="local cluster: serve Dask's dashboard (task stream, worker load) at "
                        "ADDRESS (default :8787) and print its link; needs the bokeh package")
    s.set_defaults(func=cmd_sweep)
    return s


def cmd_sweep(args: argparse.Namespace) -> int:
    if args.workers is not None and args.workers < 1:
        print("nfodd: error: --workers must be >= 1", file=sys.stderr)
        return 2
    if args.dashboard is not None and args.scheduler:
        print("nfodd: error: --dashboard is for the local cluster; a running scheduler serves "
              "its own (dask scheduler --dashboard-address)", file=sys.stderr)
        return 2
    try:
        seeds = parse_seeds(args.seeds) if args.seeds is not None else None
        res = run_sweep(args.scenario, seeds, args.sets, Path(args.out),
                        duration_s=args.duration, workers=args.workers, scheduler=args.scheduler,
                        bags=args.bags, retry_failed=args.retry_failed,
                        report=not args.no_report, dashboard=args.dashboard)
    except SweepError as e:
        print(f"nfodd: error: {e}", file=sys.stderr)
        return 2
    if res.interrupted:
        return 130
    print(format_summary(res.summary, res.wall_s))
    where = f"{res.out / TABLE_PARQUET}, {res.out / TABLE_CSV}"
    if not args.no_report:
        where += f"; open {(res.out / 'index.html').resolve()}"
    print(f"nfodd sweep: table {where}", file=sys.stderr)
    return 0
