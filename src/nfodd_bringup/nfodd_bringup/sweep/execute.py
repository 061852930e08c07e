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
Running a sweep on Dask: plan, run what the journal does not hold yet, table, summary, report.

:func:`run_sweep` is the whole command without its argument parsing. The cluster is a
``LocalCluster`` of worker processes (one thread each) on this machine, or an existing cluster
reached at ``--scheduler ADDRESS``. The pending runs are mapped onto it in one call
(``Client.map`` of :func:`.task.run_one`); each row is appended to the journal as its task
ends, and the table is rewritten every :data:`TABLE_WRITE_PERIOD_S`. ``--dashboard`` serves
Dask's dashboard for a local cluster. Ctrl-C or SIGTERM shuts the cluster down and keeps the
table; the same command resumes.
"""

from __future__ import annotations

import json
import math
import os
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import List, Mapping, Optional, Sequence

from .journal import (JOURNAL, STATUS_DIVERGED, STATUS_FAILED, TABLE_CSV, Journal,
                      write_table)
from .plan import BAGS, PLAN_JSON, Plan, RunSpec, SweepError, plan_sweep
from .summary import summarise, write_summary
from .task import check_worker, error_text, run_one

#: An error text starting with this means the cluster lost the task (worker died), not the run.
CLUSTER_ERROR_PREFIX = "cluster: "
#: The table is rewritten at most this often while the sweep runs (and always at its end).
TABLE_WRITE_PERIOD_S = 2.0


class SweepProgress:
    """Runs done/total, failures, ETA on stderr: a tqdm line on a terminal, else a line per 2 s."""

    def __init__(self, total: int, skipped: int, stream=None):
        self.stream = stream or sys.stderr
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.total, self.skipped = total, skipped
        self.done = self.failed = self.diverged = 0
        self.t0 = time.perf_counter()
        self._last = 0.0
        self._bar = None  # the tqdm bar on a terminal

    def update(self, row: Mapping, running: int) -> None:
        self.done += 1
        self.failed += row.get("status") == STATUS_FAILED
        self.diverged += row.get("status") == STATUS_DIVERGED
        self.show(running)

    def show(self, running: int, force: bool = False) -> None:
        now = time.perf_counter()
        todo = self.total - self.skipped
        final = self.done >= todo
        if not (force or final or self.tty or now - self._last >= TABLE_WRITE_PERIOD_S):
            return
        self._last = now
        el = now - self.t0
        eta = el / self.done * (todo - self.done) if self.done else float("nan")
        line = (f"sweep: {self.skipped + self.done}/{self.total} runs done, {self.failed} failed, "
                f"{self.diverged} diverged, {running} running, elapsed {_hms(el)}, "
                f"ETA {_hms(eta) if math.isfinite(eta) else '?'}")
        if self.tty:
            # one tqdm line redrawn in place; the text is literal (braces escaped)
            fmt = "{bar:20} " + line.replace("{", "{{").replace("}", "}}")
            if self._bar is None:
                from tqdm import tqdm
                self._bar = tqdm(total=self.total, initial=self.skipped + self.done,
                                 bar_format=fmt, file=self.stream, ascii=" #", mininterval=0,
                                 dynamic_ncols=True)
            else:
                self._bar.bar_format = fmt
                self._bar.n = self.skipped + self.done
                self._bar.refresh()
            if final:
                self._bar.close()
        else:
            self.stream.write(line + "\n")
            self.stream.flush()


def _hms(s: float) -> str:
    s = int(round(s))
    if s >= 3600:
        return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"
    return f"{s // 60}:{s % 60:02d}"


def dask_setup(worker) -> None:
    """
    Dask preload hook of the local cluster's workers: Ctrl-C is the client's to handle.

    A terminal's Ctrl-C reaches every process of the group; the client then shuts the cluster
    down in order, so a worker ignores it instead of dying with a traceback.
    """
    if _main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)


class _Cluster:
    """A Dask client on a LocalCluster (N processes, one thread each) or an existing scheduler."""

    def __init__(self, workers: Optional[int], scheduler: Optional[str], stream,
                 dashboard: Optional[str] = None):
        import logging

        from distributed import Client, LocalCluster
        self.cluster = None
        if dashboard is not None:
            import importlib.util
            if importlib.util.find_spec("bokeh") is None:  # distributed's dashboard needs it
                raise SweepError("--dashboard needs the bokeh package (pip install bokeh) in "
                                 "the nfodd environment")
        try:
            if scheduler:
                self.client = Client(scheduler, timeout="30s")
                self.describe = f"scheduler {scheduler}"
            else:
                self.cluster = LocalCluster(n_workers=workers, threads_per_worker=1,
                                            processes=True, dashboard_address=dashboard,
                                            host="127.0.0.1", silence_logs=logging.ERROR,
                                            preload=[__name__])
                self.client = Client(self.cluster)
                self.describe = f"local cluster, {workers} worker processes"
                if dashboard is not None:
                    self.describe += f"; dashboard {self.client.dashboard_link}"
        except Exception as e:  # noqa: BLE001 - OSError, TimeoutError, ValueError (address)
            self.close()
            if scheduler:
                raise SweepError(f"cannot reach the Dask scheduler at {scheduler}: "
                                 f"{error_text(e)}") from None
            raise SweepError(f"cannot start a local Dask cluster: {error_text(e)}") from None
        try:
            self.client.wait_for_workers(1, timeout=120)
        except Exception:  # noqa: BLE001 - distributed raises TimeoutError flavours
            self.close()
            raise SweepError(f"no Dask worker registered with {scheduler or 'the local cluster'} "
                             "within 120 s") from None
        try:
            info = self.client.run(check_worker)
        except Exception as e:  # noqa: BLE001
            self.close()
            raise SweepError(f"a Dask worker cannot run nfodd ({error_text(e)}); start the "
                             "workers in the nfodd environment (source scripts/env.sh)") from None
        n = len(info)
        self.describe += f" ({n} worker{'s' if n != 1 else ''} registered)" if scheduler else ""
        self.stream = stream

    def close(self) -> None:
        for obj in (getattr(self, "client", None), self.cluster):
            if obj is not None:
                try:
                    obj.close()
                except Exception:  # noqa: BLE001 - shutting down after an interrupt
                    pass


@dataclass
class SweepResult:
    plan: Plan
    rows: List[dict]            # the plan's rows (finished ones), in plan order
    interrupted: bool
    wall_s: float
    summary: Optional[dict] = None
    out: Optional[Path] = None


def _default_workers() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:
        return max(1, os.cpu_count() or 1)


def run_sweep(scenario: str, seeds: Optional[Sequence[int]], sets: Sequence[str], out: Path, *,
              duration_s: Optional[float] = None, workers: Optional[int] = None,
              scheduler: Optional[str] = None, bags: bool = False, retry_failed: bool = False,
              report: bool = True, stream=None, dashboard: Optional[str] = None) -> SweepResult:
    """Plan, run what the journal in ``out`` does not hold yet, write table, summary, report."""
    stream = stream or sys.stderr
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise SweepError(f"{out} is a file; choose another --out")
    plan = plan_sweep(scenario, seeds, sets, duration_s, out / BAGS if bags else None)
    prev = out / PLAN_JSON
    if prev.exists():
        try:
            old = json.loads(prev.read_text()).get("scenario")
        except ValueError:
            old = None
        if old is not None and old != plan.scenario:
            raise SweepError(f"{out} holds a sweep of {old}; choose another --out")
    try:
        out.mkdir(parents=True, exist_ok=True)
        prev.write_text(plan.to_json() + "\n")
    except OSError as exc:  # e.g. a path below a regular file, a read-only directory
        raise SweepError(f"--out {out}: cannot write there: {exc.strerror or exc}") from None
    journal = Journal(out / JOURNAL)
    if journal.skipped_lines:
        print(f"nfodd sweep: {journal.skipped_lines} torn line(s) in {JOURNAL} skipped (a killed "
              "sweep); those runs are done again", file=stream)

    def finished(spec: RunSpec) -> bool:
        row = journal.rows.get(spec.run_id)
        if row is None:
            return False
        if spec.bag_dir and not Path(spec.bag_dir).is_dir() and row.get("status") != STATUS_FAILED:
            return False  # asked for bags now: redo the runs that have none
        return not (retry_failed and row.get("status") == STATUS_FAILED)

    pending = [s for s in plan.runs if not finished(s)]
    skipped = len(plan.runs) - len(pending)
    nw = workers or _default_workers()
    print(f"nfodd sweep: {plan.scenario}, {len(plan.seeds)} seed(s) x {plan.combinations} "
          f"parameter combination(s) = {len(plan.runs)} runs of {plan.duration_s:g} s"
          + (f"; {skipped} already in {out} (skipped)" if skipped else "")
          + f"; output {out}", file=stream)
    keys = list(plan.sets)
    t0 = time.perf_counter()
    interrupted = False
    if pending:
        interrupted = _execute(pending, journal, out, keys, nw, scheduler,
                               SweepProgress(len(plan.runs), skipped, stream), stream, dashboard)
    journal.close()
    wall = time.perf_counter() - t0
    all_rows = list(journal.rows.values())
    write_table(out, all_rows, keys)
    rows = [journal.rows[s.run_id] for s in plan.runs if s.run_id in journal.rows]
    res = SweepResult(plan=plan, rows=rows, interrupted=interrupted, wall_s=wall, out=out)
    if interrupted:
        return res
    res.summary = summarise(plan.scenario, rows, plan.swept, plan.paper_experiment)
    res.summary["sweep_wall_s"] = wall
    res.summary["executed_runs"] = len(pending)
    write_summary(out, res.summary, wall)
    if report:
        from .report import write_sweep_report
        write_sweep_report(out, plan, rows, res.summary)
    return res


class _StopRequest:
    """
    SIGINT/SIGTERM handler that only sets a flag: the loop stops at its next turn.

    A KeyboardInterrupt raised at a random point may land inside Dask's callbacks, where it is
    swallowed; a second Ctrl-C raises at once.
    """

    def __init__(self):
        self.signum: Optional[int] = None
        self._old: dict = {}

    def __enter__(self):
        if _main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                if signal.getsignal(sig) is not signal.SIG_IGN:
                    self._old[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum, frame):
        if self.signum is not None:
            raise KeyboardInterrupt
        self.signum = signum

    def __exit__(self, *exc):
        for sig, old in self._old.items():
            signal.signal(sig, old)
        return False


def _execute(pending: Sequence[RunSpec], journal: Journal, out: Path, keys: Sequence[str],
             workers: int, scheduler: Optional[str], progress: SweepProgress, stream,
             dashboard: Optional[str] = None) -> bool:
    """Run the pending specs on the cluster; True if interrupted (Ctrl-C or SIGTERM)."""
    cluster = None
    futures: list = []
    interrupted = False
    last_write = 0.0
    try:
        cluster = _Cluster(workers, scheduler, stream, dashboard)
        print(f"nfodd sweep: {len(pending)} runs to do on {cluster.describe}", file=stream)
        from distributed import as_completed
        with _StopRequest() as stop:
            futures = cluster.client.map(run_one, [s.to_task() for s in pending],
                                         key=[f"nfodd-run-{s.run_id}" for s in pending],
                                         pure=False, retries=0)
            by_key = {f.key: s for f, s in zip(futures, pending)}
            progress.t0 = time.perf_counter()  # the ETA counts from here, not from cluster start
            left = len(futures)
            slots = max(1, sum(cluster.client.nthreads().values()))
            ac = as_completed(futures)
            while not ac.is_empty():
                if stop.signum is not None:
                    raise KeyboardInterrupt
                if not ac.has_ready():
                    time.sleep(0.1)
                    continue
                for fut in ac.next_batch(block=False):
                    journal.append(_row_of(fut, by_key[fut.key]))
                    left -= 1
                    fut.release()
                    progress.update(journal.rows[by_key[fut.key].run_id], min(left, slots))
                now = time.perf_counter()
                if now - last_write >= TABLE_WRITE_PERIOD_S:
                    write_table(out, list(journal.rows.values()), keys)
                    last_write = now
    except KeyboardInterrupt:
        interrupted = True
        print(f"\nnfodd sweep: interrupted; shutting the cluster down; {progress.done} run(s) "
              f"finished this time are in {out / TABLE_CSV}; re-run the same command to resume",
              file=stream)
        try:
            if cluster is not None and futures:
                cluster.client.cancel(futures)
        except Exception:  # noqa: BLE001
            pass
    finally:
        if cluster is not None:
            cluster.close()
    return interrupted


def _row_of(fut, spec: RunSpec) -> dict:
    """Return a finished future's row; a task the cluster lost (worker died) is a failed row."""
    try:
        return fut.result()
    except Exception as e:  # noqa: BLE001
        return {"run_id": spec.run_id, "scenario": spec.scenario, "seed": spec.seed,
                "duration_s": spec.duration_s, **spec.params, "status": STATUS_FAILED,
                "error": CLUSTER_ERROR_PREFIX + error_text(e), "wall_s": float("nan"),
                "worker": "", "finished_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}


def _main_thread() -> bool:
    import threading
    return threading.current_thread() is threading.main_thread()
