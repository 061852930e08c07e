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
- ``index.html``, ``*.png``: the sweep report (:mod:`nfodd_bringup.sweep_report`).
- ``bags/<run-id>/``: with ``--bags``, each run's bag, as ``nfodd run`` writes it.
- ``sweep.json``: the last command's plan (scenario, seeds, parameter values).

A run is keyed by its id, a hash of the fully resolved scenario (name, seed, duration and every
node parameter, ``Scenario.to_json``): re-running a command with the same ``--out`` skips the runs
already in the journal. A run that raises is a ``failed`` row with the error; one whose signals or
metrics are not finite, or whose slider touches the disk after take-off, is a ``diverged`` row
with the reason; one whose AIC switched itself off (the head left to the compensator loop) is a
``degraded`` row with the cause. None of them stops the sweep.

The paper's acceptance bars (the numbers of ``tests/test_paper_results.py`` and the README's
Results table) live in :data:`PAPER_BARS` below, with the direction in which each metric gets
worse in :data:`WORSE_WHEN`.
"""

from __future__ import annotations

import argparse
import hashlib
import itertools
import json
import math
import os
import signal
import socket
import sys
import time
import traceback
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, Iterable, List, Mapping, Optional, Sequence, Tuple

JOURNAL = "runs.jsonl"
TABLE_PARQUET = "runs.parquet"
TABLE_CSV = "runs.csv"
SUMMARY_JSON = "summary.json"
SUMMARY_TXT = "summary.txt"
PLAN_JSON = "sweep.json"
BAGS = "bags"

STATUS_OK, STATUS_FAILED, STATUS_DIVERGED = "ok", "failed", "diverged"
#: the AIC switched itself off (``nfodd run`` exit 4); the cause is in the error column
STATUS_DEGRADED = "degraded"
#: An error text starting with this means the cluster lost the task (worker died), not the run.
CLUSTER_ERROR_PREFIX = "cluster: "
#: Environment variable ``KEY=VALUE`` (a row column, e.g. ``adaptive_modeler.model_gamma=0``):
#: runs whose parameter equals VALUE raise an injected error, so tests (and users checking a
#: cluster) can see failing runs become rows without a core that really fails.
INJECT_FAILURE_ENV = "NFODD_SWEEP_INJECT_FAILURE"
#: The table is rewritten at most this often while the sweep runs (and always at its end).
TABLE_WRITE_PERIOD_S = 2.0


class SweepError(Exception):
    """A user error, printed as one line before anything runs."""


# ---------------------------------------------------------------------------------------------
# The paper's bars (one place; tests/test_paper_results.py and the README Results table quote
# the same numbers).

@dataclass(frozen=True)
class Bar:
    """An acceptance bar: ``lo <= metric <= hi`` (either side may be open)."""

    metric: str
    lo: Optional[float]
    hi: Optional[float]
    paper: str

    def met(self, value: Any) -> bool:
        try:
            v = float(value)
        except (TypeError, ValueError):
            return False
        if not math.isfinite(v):
            return False
        return (self.lo is None or v >= self.lo) and (self.hi is None or v <= self.hi)

    def text(self) -> str:
        if self.lo is not None and self.hi is not None:
            return f"{self.lo:g} <= {self.metric} <= {self.hi:g}"
        if self.lo is not None:
            return f"{self.metric} >= {self.lo:g}"
        return f"{self.metric} <= {self.hi:g}"


_NO_CONTACT = Bar("contact_after_takeoff_samples", None, 0.0,
                  "the slider never touches the disk after take-off")

#: paper experiment (``AnalysisSpec.paper_experiment``, derived from the parameters) -> its
#: bars (paper section 4; tests/test_paper_results.py).
PAPER_BARS: Dict[str, Tuple[Bar, ...]] = {
    "tracking": (
        Bar("disk_deformation_pp_nm", 1800.0, 2200.0, "a 2 um deformation (+-10 %)"),
        Bar("tracking_error_peak_nm", None, 50.0, "tracking error within +-50 nm (fig. 10)"),
    ),
    "hysteresis-50um": (
        Bar("hysteresis_width_open_pct", 13.0, 17.0, "15 % open-loop imprecision (+-2)"),
        Bar("hysteresis_reduction_pct", 90.0, None, "hysteresis reduced 90 % (fig. 7)"),
    ),
    "hysteresis-5um": (),  # the paper: "a straight line", no number
    "flying-height-1650": (
        Bar("fh_variation_reduction_pct", 67.0, None, "flying-height variation -67 % (fig. 14)"),
        Bar("fh_mean_error_after_nm", -50.0, 50.0, "mean flying height at the setpoint (+-50 nm)"),
        _NO_CONTACT,
    ),
    "flying-height-800": (
        Bar("fh_variation_reduction_pct", 65.0, None, "flying-height variation -65 % (fig. 15)"),
        Bar("fh_mean_error_after_nm", -50.0, 50.0, "mean flying height at the setpoint (+-50 nm)"),
        _NO_CONTACT,
    ),
}

#: metric -> "high" (worse when larger), "low" (worse when smaller), "abs" (worse away from 0).
WORSE_WHEN: Dict[str, str] = {
    "tracking_error_peak_nm": "high", "tracking_error_rms_nm": "high",
    "tracking_error_vs_disk_peak_nm": "high", "tracking_error_pct": "high",
    "hysteresis_width_open_pct": "high", "hysteresis_width_aic_pct": "high",
    "hysteresis_reduction_pct": "low",
    "fh_pp_after_nm": "high", "fh_variation_reduction_pct": "low",
    "fh_mean_error_after_nm": "abs", "convergence_time_s": "high",
    "contact_samples": "high", "contact_after_takeoff_samples": "high",
    "model_error_db": "high", "model_error_db_end": "high",
}


def bars_for(paper_experiment: Optional[str]) -> Tuple[Bar, ...]:
    """Return the bars of a paper experiment (``AnalysisSpec.paper_experiment``); none if None."""
    return PAPER_BARS.get(paper_experiment, ()) if paper_experiment else ()


# ---------------------------------------------------------------------------------------------
# Planning: seeds, --set values, run specs

def parse_seeds(text: str) -> List[int]:
    """``"1-50"``, ``"3"``, ``"1,4,10-12"`` -> sorted unique seeds."""
    seeds: set = set()
    for part in str(text).split(","):
        part = part.strip()
        try:
            if "-" in part[1:]:
                a, b = part.split("-", 1) if not part.startswith("-") else (part, "")
                lo, hi = int(a), int(b)
                if hi < lo:
                    raise ValueError
                seeds.update(range(lo, hi + 1))
            else:
                seeds.add(int(part))
        except ValueError:
            raise SweepError(f"--seeds: '{part}' is not a seed or a range like 1-50") from None
    if any(s < 0 for s in seeds):
        raise SweepError("--seeds: seeds must be >= 0")
    return sorted(seeds)


def node_parameters() -> Dict[str, set]:
    """Node name -> the parameter names it declares (as the graph's nodes declare them)."""
    import dataclasses

    from nfodd_aic.controller import ControllerConfig
    from nfodd_aic.modeler import ModelerConfig
    from nfodd_plant_sim.plant import FIELD_SECTION
    from nfodd_sensors.ldv import LdvConfig, describe_dual_ldv_config
    return {
        "plant_sim": set(FIELD_SECTION) | {f"{s}.{k}" for k, s in FIELD_SECTION.items()},
        "ldv_sensors": ({d["name"] for d in describe_dual_ldv_config()}
                        | {f.name for f in dataclasses.fields(LdvConfig)}),
        "adaptive_modeler": {f.name for f in dataclasses.fields(ModelerConfig)},
        "inverse_controller": {f.name for f in dataclasses.fields(ControllerConfig)},
    }


def resolve_key(key: str, known: Optional[Mapping[str, set]] = None) -> Tuple[str, str]:
    """``node.param`` or a bare ``param`` declared by exactly one node -> (node, param)."""
    known = node_parameters() if known is None else known
    node, _, name = key.partition(".")
    if name and node in known:
        if name not in known[node]:
            raise SweepError(f"--set {key}: node {node} has no parameter '{name}'")
        return node, name
    owners = [n for n, names in known.items() if key in names]
    if not owners:
        raise SweepError(f"--set {key}: no node declares a parameter '{key}' (write node.param; "
                         f"nodes: {', '.join(known)})")
    if len(owners) > 1:
        raise SweepError(f"--set {key}: declared by {', '.join(owners)}; write "
                         f"{owners[0]}.{key}")
    return owners[0], key


def parse_set(text: str, known: Optional[Mapping[str, set]] = None
              ) -> Tuple[str, List[Any]]:
    """``key=v1,v2`` -> ("node.param", [v1, v2]); values are YAML scalars as in ``-p k:=v``."""
    import yaml
    key, eq, vals = text.partition("=")
    key = key.strip()
    if not eq or not key:
        raise SweepError(f"--set {text}: expected key=value[,value...]")
    node, name = resolve_key(key, known)
    values = []
    for v in vals.split(","):
        v = v.strip()
        if not v:
            raise SweepError(f"--set {text}: empty value")
        try:
            parsed = yaml.safe_load(v)
        except yaml.YAMLError:
            parsed = v
        if isinstance(parsed, (dict, list)) or parsed is None:
            raise SweepError(f"--set {text}: '{v}' is not a scalar value")
        values.append(parsed)
    if len(set(map(repr, values))) != len(values):
        raise SweepError(f"--set {text}: a value is given twice")
    return f"{node}.{name}", values


@dataclass
class RunSpec:
    """One run: what a worker needs (the resolved scenario as JSON) and its table key."""

    run_id: str
    scenario: str
    seed: int
    duration_s: float
    params: Dict[str, Any]            # swept "node.param" -> value
    scenario_json: str
    bag_dir: Optional[str] = None

    def to_task(self) -> dict:
        return dict(self.__dict__)


@dataclass
class Plan:
    scenario: str
    seeds: List[int]
    sets: Dict[str, List[Any]]
    duration_s: float
    runs: List[RunSpec] = field(default_factory=list)
    #: the paper experiment the base scenario's parameters reproduce (None: no paper bars)
    paper_experiment: Optional[str] = None

    @property
    def swept(self) -> List[str]:
        """Return the keys given more than one value (the others only set a parameter)."""
        return [k for k, v in self.sets.items() if len(v) > 1]

    @property
    def combinations(self) -> int:
        return math.prod(len(v) for v in self.sets.values()) if self.sets else 1

    def to_json(self) -> str:
        return json.dumps({"scenario": self.scenario, "seeds": self.seeds, "sets": self.sets,
                           "duration_s": self.duration_s, "runs": len(self.runs)}, indent=2)


def run_id_of(scenario_json: str) -> str:
    return hashlib.sha1(scenario_json.encode("utf-8")).hexdigest()[:12]


def plan_sweep(scenario: str, seeds: Optional[Sequence[int]], sets: Sequence[str],
               duration_s: Optional[float] = None, bags_root: Optional[Path] = None) -> Plan:
    """Every run of a sweep, each parameter combination checked before anything runs."""
    from nfodd_common.params import ConfigError

    from .inprocess import build_stages
    from .analysis_spec import MetricsError, analysis_spec
    from .scenarios import load_scenario
    try:
        base = load_scenario(scenario, duration_s=duration_s)
        experiment = analysis_spec(base).paper_experiment
    except (ConfigError, MetricsError) as e:
        raise SweepError(f"{scenario}: {e}") from None
    known = node_parameters()
    parsed: Dict[str, List[Any]] = {}
    for s in sets:
        key, values = parse_set(s, known)
        if key in parsed:
            raise SweepError(f"--set {key} is given twice")
        parsed[key] = values
    seeds = list(seeds) if seeds else [base.seed]
    plan = Plan(scenario=base.name, seeds=seeds, sets=parsed, duration_s=base.duration_s,
                paper_experiment=experiment)
    keys = list(parsed)
    combos = [dict(zip(keys, vals)) for vals in itertools.product(*(parsed[k] for k in keys))]
    for combo in combos:  # every node parameter checked, as `nfodd run` does
        scn = _apply(load_scenario(scenario, seed=seeds[0], duration_s=duration_s), combo)
        try:
            build_stages(scn)
            scn.metrics_spec()
        except (ConfigError, MetricsError, ValueError) as e:
            what = " ".join(f"{k}={v}" for k, v in combo.items())
            raise SweepError(f"--set {what}: {e}" if what else f"{scenario}: {e}") from None
    for seed in seeds:  # seeds outer: an interrupted sweep has covered every combination evenly
        for combo in combos:
            scn = _apply(load_scenario(scenario, seed=seed, duration_s=duration_s), combo)
            sj = scn.to_json()
            rid = run_id_of(sj)
            bag = os.fspath(Path(bags_root).resolve() / rid) if bags_root is not None else None
            plan.runs.append(RunSpec(run_id=rid, scenario=scn.name, seed=seed,
                                     duration_s=scn.duration_s, params=dict(combo),
                                     scenario_json=sj, bag_dir=bag))
    return plan


def _apply(scn, combo: Mapping[str, Any]):
    for key, value in combo.items():
        node, name = key.split(".", 1)
        scn.params.setdefault(node, {})[name] = value
    return scn


# ---------------------------------------------------------------------------------------------
# One run (executed on a Dask worker)

def _error_text(exc: BaseException) -> str:
    tb = traceback.extract_tb(exc.__traceback__)
    where = f" (at {Path(tb[-1].filename).name}:{tb[-1].lineno} in {tb[-1].name})" if tb else ""
    msg = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {msg}{where}"


def divergence_reasons(scn, result, metrics: Mapping[str, Any], extra: Mapping[str, Any]
                       ) -> List[str]:
    """Why a run that finished is not a valid result (empty: it is)."""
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


def _run_extras(result) -> Dict[str, float]:
    import numpy as np

    from nfodd_common import constants as C
    from nfodd_common import topics as T
    plant = result.stats.get("plant", {})
    nan = float("nan")
    takeoff = plant.get("takeoff_time_s")
    touchdown = plant.get("first_touchdown_time_s")
    fh = result.signals.get(T.PLANT_FLYING_HEIGHT_NM)
    after = nan
    if takeoff is not None and fh is not None:
        after = float(np.count_nonzero(fh[C.samples(takeoff):] <= 0.0))
    return {"takeoff_time_s": nan if takeoff is None else float(takeoff),
            "touchdown_time_s": nan if touchdown is None else float(touchdown),
            "contact_after_takeoff_samples": after,
            "drive_limited_samples": float(result.stats.get("drive_limited_samples", 0))}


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

        from .inprocess import run_inprocess
        from .metrics import compute_metrics
        from .scenarios import Scenario
        scn = Scenario.from_json(task["scenario_json"])
        _inject_failure(row)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            with np.errstate(all="warn"):
                result = run_inprocess(scn)
                metrics = compute_metrics(scn.metrics_spec(), result.signals)
        extra = _run_extras(result)
        reasons = divergence_reasons(scn, result, metrics, extra)
        if task.get("bag_dir"):
            _write_bag(result, Path(task["bag_dir"]))
            row["bag"] = task["bag_dir"]
        from .metrics import aic_switched_off
        off = aic_switched_off(result.stats.get("controller_guard_events", ()))
        row["status"] = STATUS_DIVERGED if reasons else (STATUS_DEGRADED if off else STATUS_OK)
        row["error"] = "; ".join(reasons) or (off or "")
        row.update({k: float(v) for k, v in metrics.items()
                    if not k.startswith("_") and isinstance(v, (int, float))})
        row.update(extra)
        row["missing_metrics"] = ", ".join(m.split(":", 1)[0] for m in metrics.get("_missing", []))
    except Exception as exc:  # noqa: BLE001 - a failing run is a row, not the end of the sweep
        row["status"] = STATUS_FAILED
        row["error"] = _error_text(exc)
    msgs = sorted({f"{w.category.__name__}: {w.message}" for w in caught})
    row["warnings"] = "; ".join(msgs[:5]) + (f" (+{len(msgs) - 5} more)" if len(msgs) > 5 else "")
    row["wall_s"] = time.perf_counter() - t0
    row["worker"] = _where()
    row["finished_utc"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    return row


def _write_bag(result, bag_dir: Path) -> None:
    """Write the run's bag to bag_dir via a sibling directory, so a kill leaves no half bag."""
    import shutil

    from .recording import write_inprocess_bag
    tmp = bag_dir.with_name(bag_dir.name + ".partial")
    for d in (tmp, bag_dir):
        if d.exists():
            shutil.rmtree(d)
    bag_dir.parent.mkdir(parents=True, exist_ok=True)
    write_inprocess_bag(result, tmp)
    os.replace(tmp, bag_dir)


# ---------------------------------------------------------------------------------------------
# Journal and table

class Journal:
    """Append-only JSON lines, one per finished run; a torn last line (a kill) is skipped."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.rows: Dict[str, dict] = {}
        self.skipped_lines = 0
        if self.path.exists():
            for line in self.path.read_text(encoding="utf-8").splitlines():
                if not line.strip():
                    continue
                try:
                    row = json.loads(line)
                    self.rows[row["run_id"]] = row
                except (ValueError, KeyError, TypeError):
                    self.skipped_lines += 1
        self._fh = None

    def append(self, row: dict) -> None:
        if self._fh is None:
            torn = self.path.exists() and self.path.stat().st_size > 0 and \
                not self.path.read_bytes().endswith(b"\n")
            self._fh = open(self.path, "a", encoding="utf-8")
            if torn:
                self._fh.write("\n")
        self._fh.write(json.dumps(row, sort_keys=True) + "\n")
        self._fh.flush()
        os.fsync(self._fh.fileno())
        self.rows[row["run_id"]] = row

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None


_FIRST = ("run_id", "scenario", "seed", "duration_s")
_LAST = ("takeoff_time_s", "touchdown_time_s", "contact_after_takeoff_samples",
         "drive_limited_samples", "missing_metrics", "warnings", "bag", "worker", "finished_utc")


def table_columns(rows: Iterable[Mapping], param_keys: Sequence[str] = ()) -> List[str]:
    """Column order: key, swept parameters, status/error/wall time, metrics, run facts."""
    seen: Dict[str, None] = {}
    for r in rows:
        for k in r:
            seen.setdefault(k, None)
    params = [k for k in param_keys if k in seen] + \
        sorted(k for k in seen if "." in k and k not in param_keys)
    head = [c for c in _FIRST if c in seen] + params + \
        [c for c in ("status", "error", "wall_s") if c in seen]
    tail = [c for c in _LAST if c in seen]
    metrics = [k for k in seen if k not in head and k not in tail]
    return head + metrics + tail


def rows_frame(rows: Sequence[Mapping], param_keys: Sequence[str] = ()):
    import pandas as pd
    cols = table_columns(rows, param_keys)
    df = pd.DataFrame(list(rows), columns=cols)

    def absent(v) -> bool:
        return v is None or (isinstance(v, float) and math.isnan(v))

    for c in df.columns:  # Parquet needs one type per column: mixed values become text
        if df[c].dtype == object:
            vals = [v for v in df[c] if not absent(v)]
            kinds = {type(v) for v in vals}
            if kinds and kinds != {str} and kinds != {bool}:
                df[c] = [None if absent(v) else str(v) for v in df[c]]
            else:
                df[c] = [None if absent(v) else v for v in df[c]]
    return df


def write_table(out: Path, rows: Sequence[Mapping], param_keys: Sequence[str] = ()) -> List[Path]:
    """runs.parquet (if pyarrow is there) and runs.csv, each replaced atomically."""
    df = rows_frame(rows, param_keys)
    written = []
    csv = out / TABLE_CSV
    tmp = csv.with_suffix(".csv.tmp")
    df.to_csv(tmp, index=False)
    os.replace(tmp, csv)
    written.append(csv)
    import importlib.util
    if importlib.util.find_spec("pyarrow") is None:
        return written
    pq = out / TABLE_PARQUET
    tmp = pq.with_suffix(".parquet.tmp")
    df.to_parquet(tmp, index=False)
    os.replace(tmp, pq)
    written.append(pq)
    return written


def read_table(out: Path):
    """Read the table of a sweep directory (Parquet if present, else CSV) as a DataFrame."""
    import pandas as pd
    out = Path(out)
    if (out / TABLE_PARQUET).exists():
        return pd.read_parquet(out / TABLE_PARQUET)
    return pd.read_csv(out / TABLE_CSV)


# ---------------------------------------------------------------------------------------------
# Summary

PERCENTILES = (5, 50, 95)


def metric_keys(rows: Sequence[Mapping]) -> List[str]:
    """Numeric per-run metrics in the rows (the table's metric columns plus the contact count)."""
    skip = set(_FIRST) | {"status", "error", "wall_s", "worker", "finished_utc", "bag",
                          "missing_metrics", "warnings", "takeoff_time_s", "touchdown_time_s",
                          "drive_limited_samples", "setpoint_nm"}
    keys: Dict[str, None] = {}
    for r in rows:
        for k, v in r.items():
            if k in skip or "." in k or isinstance(v, bool) or not isinstance(v, (int, float)):
                continue
            keys.setdefault(k, None)
    return list(keys)


def worst_of(metric: str, values: Sequence[float], bars: Sequence[Bar] = ()) -> Optional[float]:
    """Return the worst finite value by :data:`WORSE_WHEN` (or a bar's band); None: undirected."""
    vals = [v for v in values if math.isfinite(v)]
    if not vals:
        return None
    sense = WORSE_WHEN.get(metric)
    bar = next((b for b in bars if b.metric == metric), None)
    if bar is not None and bar.lo is not None and bar.hi is not None:
        mid = 0.5 * (bar.lo + bar.hi)
        return max(vals, key=lambda v: abs(v - mid))
    if sense is None and bar is not None:
        sense = "low" if bar.lo is not None else "high"
    if sense == "high":
        return max(vals)
    if sense == "low":
        return min(vals)
    if sense == "abs":
        return max(vals, key=abs)
    return None


def _stats(metric: str, values: Sequence[float], bars: Sequence[Bar]) -> dict:
    import numpy as np
    fin = np.array([v for v in values if isinstance(v, (int, float)) and math.isfinite(v)],
                   dtype=float)
    d: Dict[str, Any] = {"n": int(fin.size), "non_finite": int(len(values) - fin.size)}
    for p in PERCENTILES:
        d[f"p{p}"] = float(np.percentile(fin, p)) if fin.size else None
    d["worst"] = worst_of(metric, fin.tolist(), bars)
    d["mean"] = float(fin.mean()) if fin.size else None
    return d


def _bar_share(bar: Bar, rows: Sequence[Mapping]) -> dict:
    met = sum(1 for r in rows if bar.met(r.get(bar.metric)))
    return {"metric": bar.metric, "bar": bar.text(), "paper": bar.paper, "lo": bar.lo,
            "hi": bar.hi, "met": met, "runs": len(rows),
            "share": (met / len(rows)) if rows else None}


def summarise(plan_scenario: str, rows: Sequence[Mapping], param_keys: Sequence[str] = (),
              paper_experiment: Optional[str] = None) -> dict:
    """Percentiles and worst value per metric, paper-bar shares; overall and per combination."""
    bars = bars_for(paper_experiment)
    counts = {s: sum(1 for r in rows if r.get("status") == s)
              for s in (STATUS_OK, STATUS_DIVERGED, STATUS_FAILED)}
    keys = metric_keys(rows)
    for b in bars:
        if b.metric not in keys:
            keys.append(b.metric)
    walls = [float(r["wall_s"]) for r in rows if isinstance(r.get("wall_s"), (int, float))]
    out: Dict[str, Any] = {
        "scenario": plan_scenario, "runs": len(rows), **counts,
        "run_wall_s": {"sum": sum(walls), "p50": _stats("wall_s", walls, ())["p50"],
                       "max": max(walls) if walls else None},
        "metrics": {k: _stats(k, [_num(r.get(k)) for r in rows], bars) for k in keys},
        "bars": [_bar_share(b, rows) for b in bars],
        "bars_defined_in": "nfodd_bringup.sweep.PAPER_BARS",
        "failures": [{"run_id": r["run_id"], "seed": r.get("seed"),
                      "params": {k: r.get(k) for k in param_keys}, "status": r.get("status"),
                      "error": r.get("error", "")}
                     for r in rows if r.get("status") != STATUS_OK],
    }
    if param_keys:
        groups: Dict[str, List[Mapping]] = {}
        for r in rows:
            groups.setdefault(json.dumps([r.get(k) for k in param_keys]), []).append(r)
        out["groups"] = []
        for gk, grows in groups.items():
            out["groups"].append({
                "params": dict(zip(param_keys, json.loads(gk))), "runs": len(grows),
                **{s: sum(1 for r in grows if r.get("status") == s)
                   for s in (STATUS_OK, STATUS_DIVERGED, STATUS_FAILED)},
                "metrics": {k: _stats(k, [_num(r.get(k)) for r in grows], bars) for k in keys},
                "bars": [_bar_share(b, grows) for b in bars]})
    return out


def _num(v) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return float("nan")
    return float(v)


def _fmt(v) -> str:
    from .report import fmt
    return fmt(float(v)) if isinstance(v, (int, float)) and not isinstance(v, bool) else fmt(v)


def format_summary(s: Mapping, wall_s: Optional[float] = None) -> str:
    """Format the summary as plain text (what the command prints at its end)."""
    head = (f"{s['scenario']}: {s['runs']} runs: {s[STATUS_OK]} ok, {s[STATUS_DIVERGED]} "
            f"diverged, {s[STATUS_FAILED]} failed")
    if wall_s is not None:
        n = s.get("executed_runs")
        head += (f"; this invocation ran {n} of them in {wall_s:.1f} s" if n is not None
                 else f"; sweep wall time {wall_s:.1f} s")
    head += f" (sum of run wall times {s['run_wall_s']['sum']:.1f} s)"
    lines = [head, ""]
    hdr = ("metric", "n", "p5", "p50", "p95", "worst")
    body = [(k, str(m["n"]), _fmt(m["p5"]), _fmt(m["p50"]), _fmt(m["p95"]), _fmt(m["worst"]))
            for k, m in s["metrics"].items()]
    w = [max(len(r[i]) for r in [hdr] + body) for i in range(len(hdr))]
    lines.append("  ".join(h.ljust(w[0]) if i == 0 else h.rjust(w[i]) for i, h in enumerate(hdr)))
    for r in body:
        lines.append("  ".join(c.ljust(w[0]) if i == 0 else c.rjust(w[i])
                               for i, c in enumerate(r)))
    if s["bars"]:
        lines += ["", f"paper bars (share of the {s['runs']} runs that meet each):"]
        for b in s["bars"]:
            share = "-" if b["share"] is None else f"{100 * b['share']:.0f} %"
            lines.append(f"  {b['bar']:48s} {b['met']:4d}/{b['runs']:<4d} {share:>6s}   "
                         f"({b['paper']})")
    else:
        lines += ["", "no paper bars for this scenario"]
    for g in s.get("groups", []):
        what = " ".join(f"{k}={v}" for k, v in g["params"].items())
        bars = ", ".join(f"{b['metric']} {b['met']}/{b['runs']}" for b in g["bars"])
        lines.append(f"  [{what}] {g['runs']} runs, {g[STATUS_OK]} ok"
                     + (f"; bars: {bars}" if bars else ""))
    fails = s["failures"]
    if fails:
        lines += ["", f"{len(fails)} run(s) not ok:"]
        for f in fails[:10]:
            lines.append(f"  {f['run_id']} seed {f['seed']} {f['status']}: {f['error']}")
        if len(fails) > 10:
            lines.append(f"  ... and {len(fails) - 10} more (see {TABLE_CSV})")
    return "\n".join(lines)


def _json_safe(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _json_safe(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_json_safe(x) for x in v]
    return v


# ---------------------------------------------------------------------------------------------
# Orchestration

class SweepProgress:
    """Runs done/total, failures, ETA on stderr (one rewritten line on a terminal)."""

    def __init__(self, total: int, skipped: int, stream=None):
        self.stream = stream or sys.stderr
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.total, self.skipped = total, skipped
        self.done = self.failed = self.diverged = 0
        self.t0 = time.perf_counter()
        self._last = 0.0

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
            self.stream.write("\r" + line.ljust(100) + ("\n" if final else ""))
        else:
            self.stream.write(line + "\n")
        self.stream.flush()


def _hms(s: float) -> str:
    s = int(round(s))
    if s >= 3600:
        return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"
    return f"{s // 60}:{s % 60:02d}"


def _check_worker() -> str:
    """Run on each worker before the sweep: the nfodd packages import there."""
    from .inprocess import run_inprocess
    from .metrics import compute_metrics
    assert callable(run_inprocess) and callable(compute_metrics)
    return f"{socket.gethostname()} python {sys.version.split()[0]}"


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

    def __init__(self, workers: Optional[int], scheduler: Optional[str], stream):
        import logging

        from distributed import Client, LocalCluster
        self.cluster = None
        try:
            if scheduler:
                self.client = Client(scheduler, timeout="30s")
                self.describe = f"scheduler {scheduler}"
            else:
                self.cluster = LocalCluster(n_workers=workers, threads_per_worker=1,
                                            processes=True, dashboard_address=None,
                                            host="127.0.0.1", silence_logs=logging.ERROR,
                                            preload=[__name__])
                self.client = Client(self.cluster)
                self.describe = f"local cluster, {workers} worker processes"
        except Exception as e:  # noqa: BLE001 - OSError, TimeoutError, ValueError (address)
            self.close()
            if scheduler:
                raise SweepError(f"cannot reach the Dask scheduler at {scheduler}: "
                                 f"{_error_text(e)}") from None
            raise SweepError(f"cannot start a local Dask cluster: {_error_text(e)}") from None
        try:
            self.client.wait_for_workers(1, timeout=120)
        except Exception:  # noqa: BLE001 - distributed raises TimeoutError flavours
            self.close()
            raise SweepError(f"no Dask worker registered with {scheduler or 'the local cluster'} "
                             "within 120 s") from None
        try:
            info = self.client.run(_check_worker)
        except Exception as e:  # noqa: BLE001
            self.close()
            raise SweepError(f"a Dask worker cannot run nfodd ({_error_text(e)}); start the "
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
              report: bool = True, stream=None) -> SweepResult:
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
    out.mkdir(parents=True, exist_ok=True)
    prev.write_text(plan.to_json() + "\n")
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
                               SweepProgress(len(plan.runs), skipped, stream), stream)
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
    (out / SUMMARY_JSON).write_text(json.dumps(_json_safe(res.summary), indent=2) + "\n")
    (out / SUMMARY_TXT).write_text(format_summary(res.summary, wall) + "\n")
    if report:
        from .sweep_report import write_sweep_report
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
             workers: int, scheduler: Optional[str], progress: SweepProgress, stream) -> bool:
    """Run the pending specs on the cluster; True if interrupted (Ctrl-C or SIGTERM)."""
    cluster = None
    futures: list = []
    interrupted = False
    last_write = 0.0
    try:
        cluster = _Cluster(workers, scheduler, stream)
        print(f"nfodd sweep: {len(pending)} runs to do on {cluster.describe}", file=stream)
        from distributed import as_completed
        with _StopRequest() as stop:
            futures = [cluster.client.submit(run_one, s.to_task(), key=f"nfodd-run-{s.run_id}",
                                             pure=False, retries=0) for s in pending]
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
                "error": CLUSTER_ERROR_PREFIX + _error_text(e), "wall_s": float("nan"),
                "worker": "", "finished_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}


def _main_thread() -> bool:
    import threading
    return threading.current_thread() is threading.main_thread()


# ---------------------------------------------------------------------------------------------
# CLI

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
    s.set_defaults(func=cmd_sweep)
    return s


def cmd_sweep(args: argparse.Namespace) -> int:
    if args.workers is not None and args.workers < 1:
        print("nfodd: error: --workers must be >= 1", file=sys.stderr)
        return 2
    try:
        seeds = parse_seeds(args.seeds) if args.seeds is not None else None
        res = run_sweep(args.scenario, seeds, args.sets, Path(args.out),
                        duration_s=args.duration, workers=args.workers, scheduler=args.scheduler,
                        bags=args.bags, retry_failed=args.retry_failed,
                        report=not args.no_report)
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
