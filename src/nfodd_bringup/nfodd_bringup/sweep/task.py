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
One run of a sweep, executed on a Dask worker: :func:`run_one` turns a task into a table row.

A worker imports this module by its path (Dask pickles :func:`run_one` and
:func:`check_worker` by reference), so a worker must run in the nfodd environment. A run that
raises is a ``failed`` row with the error in one line. A run that finished is judged by the
run verdict (:func:`nfodd_bringup.verdict.judge`, what ``nfodd run`` exits with): a fault
(supervisor not ok at the end, contact after take-off, no take-off) is a ``diverged`` row, a
degraded run (AIC off or frozen at the end, flying height away from its setpoint) a
``degraded`` row, each with the verdict's lines; on top, a run whose signals or metrics are not
finite is ``diverged`` (:func:`divergence_reasons`). Neither raises here.
"""

from __future__ import annotations

import dataclasses
import math
import os
import socket
import sys
import time
import traceback
import warnings
from pathlib import Path
from typing import Any, Dict, List, Mapping

from .journal import STATUS_DEGRADED, STATUS_DIVERGED, STATUS_FAILED, STATUS_OK

#: Environment variable ``KEY=VALUE`` (a row column, e.g. ``adaptive_modeler.model_gamma=0``):
#: runs whose parameter equals VALUE raise an injected error, so tests (and users checking a
#: cluster) can see failing runs become rows without a core that really fails. It is read on
#: the worker: set it for the workers' processes (a local cluster's inherit the CLI's).
INJECT_FAILURE_ENV = "NFODD_SWEEP_INJECT_FAILURE"


def error_text(exc: BaseException) -> str:
    """Return an exception as one line: type, message, and where it was raised."""
    tb = traceback.extract_tb(exc.__traceback__)
    where = f" (at {Path(tb[-1].filename).name}:{tb[-1].lineno} in {tb[-1].name})" if tb else ""
    msg = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {msg}{where}"


def divergence_reasons(scn, result, metrics: Mapping[str, Any], extra: Mapping[str, Any]
                       ) -> List[str]:
    """
    Why a run that finished is not a valid result (empty: it is).

    A reason starting "non-finite" (a signal) or "contact" makes the run diverged whatever its
    AIC did; a non-finite metric (e.g. no convergence) does not when the AIC switched itself
    off (:func:`run_one`: degraded).
    """
    import numpy as np

    from nfodd_common import constants as C
    out = []
    for topic, x in result.signals.items():
        bad = np.flatnonzero(~np.isfinite(x))
        if bad.size:
            out.append(f"non-finite {topic} from t={bad[0] * C.SAMPLE_PERIOD_S:.4f} s")
    ctrl_start = float(scn.metrics_spec().get("control_start_s", 0.0))
    for k, v in metrics.items():
        if k.startswith("_") or not isinstance(v, float) or math.isfinite(v):
            continue
        if k == "convergence_time_s" and scn.duration_s <= ctrl_start:
            continue  # undefined, not diverged: the run ends before control starts
        out.append(f"{k} is {v}")
    t = extra.get("touchdown_time_s")
    if t is not None and math.isfinite(t):
        out.append(f"contact after take-off at t={t:.4f} s")
    return out


def _status(outcome, reasons: List[str]):
    """
    (status, error) of a finished run from its verdict and its divergence reasons.

    Non-finite signals, contact after take-off or a fault verdict: diverged; a degraded
    verdict (an AIC that switched itself off leaves metrics such as the convergence time
    undefined): degraded, its causes first; a non-finite metric of an ok verdict: diverged.
    """
    hard = [r for r in reasons if r.startswith(("non-finite", "contact"))]
    if hard or outcome.status == "fault":
        return STATUS_DIVERGED, "; ".join(outcome.reasons + reasons)
    if outcome.status == "degraded":
        return STATUS_DEGRADED, "; ".join(outcome.reasons + reasons)
    if reasons:
        return STATUS_DIVERGED, "; ".join(reasons)
    return STATUS_OK, ""


def _run_extras(result) -> Dict[str, float]:
    plant = result.stats.get("plant", {})
    nan = float("nan")
    takeoff = plant.get("takeoff_time_s")
    touchdown = plant.get("first_touchdown_time_s")
    return {"takeoff_time_s": nan if takeoff is None else float(takeoff),
            "touchdown_time_s": nan if touchdown is None else float(touchdown),
            "drive_limited_samples": float(result.stats.get("drive_limited_samples", 0))}


def _with_floor(scn, result) -> Mapping[str, Any]:
    """Return the run's signals and a tracking run's flutter-only floor (metrics.FLUTTER_FLOOR)."""
    from nfodd_common import topics as T

    from ..metrics import FLUTTER_FLOOR, flutter_floor_nm
    if scn.analysis_spec().kind != "tracking":
        return result.signals
    sig = result.signals
    return {**sig, FLUTTER_FLOOR: flutter_floor_nm(scn.node_params("plant_sim"), scn.seed,
                                                   sig[T.PZT_DRIVE], sig[T.PLANT_SLIDER_NM])}


def _where() -> str:
    try:
        from distributed import get_worker
        return get_worker().address
    except Exception:  # not on a Dask worker (called directly)
        return f"{socket.gethostname()}:{os.getpid()}"


def _inject_failure(row: Mapping[str, Any]) -> None:
    """Raise if :data:`INJECT_FAILURE_ENV` names this run's parameter value."""
    spec = os.environ.get(INJECT_FAILURE_ENV, "")
    key, sep, value = spec.partition("=")
    if not sep or key not in row:
        return
    try:
        hit = float(row[key]) == float(value)
    except (TypeError, ValueError):
        hit = str(row[key]) == value
    if hit:
        raise RuntimeError(f"injected failure ({INJECT_FAILURE_ENV}={spec})")


def run_one(task: Mapping[str, Any]) -> dict:
    """Run one spec and return its table row; never raises for a failing run."""
    t0 = time.perf_counter()
    row: Dict[str, Any] = {"run_id": task["run_id"], "scenario": task["scenario"],
                           "seed": int(task["seed"]), "duration_s": float(task["duration_s"])}
    row.update(task["params"])
    caught: list = []
    try:
        import numpy as np

        from ..inprocess import run_inprocess
        from ..scenarios import Scenario
        from ..verdict import judge, record_from_result
        scn = Scenario.from_json(task["scenario_json"])
        _inject_failure(row)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            with np.errstate(all="warn"):
                result = run_inprocess(scn)
                rec = dataclasses.replace(record_from_result(result),
                                          signals=_with_floor(scn, result))
                outcome = judge(scn.analysis_spec(), rec)
        metrics = outcome.metrics
        extra = _run_extras(result)
        reasons = divergence_reasons(scn, result, metrics, extra)
        if task.get("bag_dir"):
            _write_bag(result, Path(task["bag_dir"]))
            row["bag"] = task["bag_dir"]
        row["status"], row["error"] = _status(outcome, reasons)
        row["verdict"] = outcome.status
        row.update({k: float(v) for k, v in metrics.items()
                    if not k.startswith("_") and isinstance(v, (int, float))})
        row.update(extra)
        # the controller guard at the end (ok / frozen / off) and its number of actions
        from nfodd_common.topics import AIC_CONTROLLER_GUARD
        ctrl_guard = result.events.get(AIC_CONTROLLER_GUARD) or []
        row["aic_final_state"] = ctrl_guard[-1][2] if ctrl_guard else ""
        row["aic_guard_actions"] = float(max(0, len(ctrl_guard) - 1))
        row["missing_metrics"] = ", ".join(m.split(":", 1)[0] for m in metrics.get("_missing", []))
    except Exception as exc:  # noqa: BLE001 - a failing run is a row, not the end of the sweep
        row["status"] = STATUS_FAILED
        row["error"] = error_text(exc)
    msgs = sorted({f"{w.category.__name__}: {w.message}" for w in caught})
    row["warnings"] = "; ".join(msgs[:5]) + (f" (+{len(msgs) - 5} more)" if len(msgs) > 5 else "")
    row["wall_s"] = time.perf_counter() - t0
    row["worker"] = _where()
    row["finished_utc"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    return row


def _write_bag(result, bag_dir: Path) -> None:
    """Write the run's bag to bag_dir via a sibling directory, so a kill leaves no half bag."""
    import shutil

    from ..recording import write_inprocess_bag
    tmp = bag_dir.with_name(bag_dir.name + ".partial")
    for d in (tmp, bag_dir):
        if d.exists():
            shutil.rmtree(d)
    bag_dir.parent.mkdir(parents=True, exist_ok=True)
    write_inprocess_bag(result, tmp)
    os.replace(tmp, bag_dir)


def check_worker() -> str:
    """Run on each worker before the sweep: the nfodd packages import there."""
    from ..inprocess import run_inprocess
    from ..verdict import judge
    assert callable(run_inprocess) and callable(judge)
    return f"{socket.gethostname()} python {sys.version.split()[0]}"
