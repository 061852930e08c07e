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

"""
``nfodd sweep``: Monte Carlo and parameter sweeps of the in-process runner on Dask.

Every combination of seeds x the cartesian product of the ``--set`` values is one run of
:func:`nfodd_bringup.inprocess.run_inprocess` followed by
:func:`nfodd_bringup.metrics.compute_metrics`, executed as one task on a ``dask.distributed``
cluster: a ``LocalCluster`` of worker processes (one thread each) on this machine, or an existing
cluster reached at ``--scheduler ADDRESS``.

Output directory (``--out DIR``):

- ``runs.jsonl``: the journal, one JSON object per finished run, appended and flushed as each
  run ends; the source of truth for resuming.
- ``runs.parquet``, ``runs.csv``: the table, one row per run (the journal's last record per run
  id), rewritten atomically while the sweep runs and at its end.
- ``summary.json``, ``summary.txt``: p5/p50/p95/worst per metric and the share of runs meeting
  each paper bar (:data:`PAPER_BARS`), overall and per parameter combination.
- ``index.html``, ``*.png``: the sweep report (:mod:`.report`).
- ``bags/<run-id>/``: with ``--bags``, each run's bag, as ``nfodd run`` writes it.
- ``sweep.json``: the last command's plan (scenario, seeds, parameter values).

A run is keyed by its id, a hash of the fully resolved scenario (name, seed, duration and every
node parameter, ``Scenario.to_json``): re-running a command with the same ``--out`` skips the runs
already in the journal. A run that raises is a ``failed`` row with the error; one whose signals or
metrics are not finite, or whose slider touches the disk after take-off, is a ``diverged`` row
with the reason; one whose AIC switched itself off (the head left to the compensator loop) is a
``degraded`` row with the cause. None of them stops the sweep.

The paper's acceptance bars (the numbers of ``tests/test_paper_results.py`` and the README's
results table) live in :data:`PAPER_BARS` (:mod:`.bars`), with the direction in which each metric
gets worse in :data:`WORSE_WHEN`.

Modules, one concern each, in import order (a module imports only those above it):

- :mod:`.bars`: the paper's bars (:class:`Bar`, :data:`PAPER_BARS`, :data:`WORSE_WHEN`).
- :mod:`.plan`: seeds, ``--set`` values, run ids, :func:`plan_sweep` (:class:`SweepError`).
- :mod:`.journal`: the journal and the table (:class:`Journal`, :func:`write_table`,
  :func:`read_table`), the row statuses.
- :mod:`.task`: one run on a Dask worker (:func:`run_one`, :func:`divergence_reasons`, the
  :data:`INJECT_FAILURE_ENV` hook); workers import it by this path.
- :mod:`.summary`: percentiles, worst values, paper-bar shares (:func:`summarise`,
  :func:`format_summary`).
- :mod:`.report`: figures and ``index.html`` (matplotlib; imported only to write them).
- :mod:`.execute`: the Dask cluster, the progress line, Ctrl-C, :func:`run_sweep`.
- :mod:`.cli`: ``nfodd sweep``'s options and help (:func:`add_parser`).

This package imports only the standard library at its top (numpy, pandas, Dask and matplotlib
where they are used), so ``nfodd --help`` stays fast.
"""

from .bars import PAPER_BARS, WORSE_WHEN, Bar, bars_for
from .cli import EPILOG, HELP, add_parser, cmd_sweep
from .execute import (CLUSTER_ERROR_PREFIX, TABLE_WRITE_PERIOD_S, SweepProgress, SweepResult,
                      dask_setup, run_sweep)
from .journal import (JOURNAL, STATUS_DEGRADED, STATUS_DIVERGED, STATUS_FAILED, STATUS_OK,
                      TABLE_CSV, TABLE_PARQUET, Journal, read_table, rows_frame, table_columns,
                      write_table)
from .plan import (BAGS, PLAN_JSON, Plan, RunSpec, SweepError, node_parameters, parse_seeds,
                   parse_set, plan_sweep, resolve_key, run_id_of)
from .summary import (PERCENTILES, SUMMARY_JSON, SUMMARY_TXT, format_summary, metric_keys,
                      summarise, worst_of, write_summary)
from .task import INJECT_FAILURE_ENV, check_worker, divergence_reasons, error_text, run_one

__all__ = [
    "BAGS", "Bar", "CLUSTER_ERROR_PREFIX", "EPILOG", "HELP", "INJECT_FAILURE_ENV", "JOURNAL",
    "Journal", "PAPER_BARS", "PERCENTILES", "PLAN_JSON", "Plan", "RunSpec", "STATUS_DEGRADED",
    "STATUS_DIVERGED", "STATUS_FAILED", "STATUS_OK", "SUMMARY_JSON", "SUMMARY_TXT", "SweepError",
    "SweepProgress",
    "SweepResult", "TABLE_CSV", "TABLE_PARQUET", "TABLE_WRITE_PERIOD_S", "WORSE_WHEN",
    "add_parser", "bars_for", "check_worker", "cmd_sweep", "dask_setup", "divergence_reasons",
    "error_text", "format_summary", "metric_keys", "node_parameters", "parse_seeds", "parse_set",
    "plan_sweep", "read_table", "resolve_key", "rows_frame", "run_id_of", "run_one", "run_sweep",
    "summarise", "table_columns", "worst_of", "write_summary", "write_table",
]
