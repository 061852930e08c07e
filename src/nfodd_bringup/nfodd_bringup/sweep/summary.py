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
The summary of a sweep: p5/p50/p95/worst per metric and the share of runs meeting each bar.

The percentiles are pandas' (``DataFrame.quantile``, linear interpolation, non-finite values
left out), over a frame of the runs' metrics (:func:`metric_frame`).

Overall and per parameter combination; :func:`summarise` builds it from the rows,
:func:`format_summary` prints it, :func:`write_summary` writes ``summary.json`` and
``summary.txt``. "Worst" follows :data:`.bars.WORSE_WHEN` (or the bar's band); a failed run
meets no bar.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Sequence

from .bars import WORSE_WHEN, Bar, bars_for
from .journal import (FIRST_COLUMNS, STATUS_DEGRADED, STATUS_DIVERGED, STATUS_FAILED, STATUS_OK,
                      TABLE_CSV)

SUMMARY_JSON = "summary.json"
SUMMARY_TXT = "summary.txt"

PERCENTILES = (5, 50, 95)


def metric_keys(rows: Sequence[Mapping]) -> List[str]:
    """Numeric per-run metrics in the rows (the table's metric columns plus the contact count)."""
    skip = set(FIRST_COLUMNS) | {"status", "error", "wall_s", "worker", "finished_utc", "bag",
                                 "missing_metrics", "warnings", "takeoff_time_s",
                                 "touchdown_time_s", "drive_limited_samples", "setpoint_nm"}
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


def metric_frame(rows: Sequence[Mapping], keys: Sequence[str]):
    """Return the runs' metrics as a float DataFrame, a column per key; non-finite ones NaN."""
    import numpy as np
    import pandas as pd
    df = pd.DataFrame({k: [_num(r.get(k)) for r in rows] for k in keys}, index=range(len(rows)),
                      columns=list(keys), dtype=float)
    return df.replace([np.inf, -np.inf], np.nan)


def _stats_of(df, bars: Sequence[Bar]) -> Dict[str, dict]:
    """
    Per column: n finite, non-finite count, p5/p50/p95 (linear interpolation), worst, mean.

    pandas skips the NaN (non-finite) values; a column with none finite has None statistics.
    """
    qs = [p / 100 for p in PERCENTILES]
    q = df.quantile(qs)
    n, mean = df.count(), df.mean()
    out: Dict[str, dict] = {}
    for k in df.columns:
        nk = int(n[k])
        d: Dict[str, Any] = {"n": nk, "non_finite": int(len(df) - nk)}
        for p, qv in zip(PERCENTILES, qs):
            d[f"p{p}"] = float(q.at[qv, k]) if nk else None
        d["worst"] = worst_of(k, df[k].dropna().tolist(), bars)
        d["mean"] = float(mean[k]) if nk else None
        out[k] = d
    return out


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
              for s in (STATUS_OK, STATUS_DEGRADED, STATUS_DIVERGED, STATUS_FAILED)}
    keys = metric_keys(rows)
    for b in bars:
        if b.metric not in keys:
            keys.append(b.metric)
    walls = [float(r["wall_s"]) for r in rows if isinstance(r.get("wall_s"), (int, float))]
    out: Dict[str, Any] = {
        "scenario": plan_scenario, "runs": len(rows), **counts,
        "run_wall_s": {"sum": sum(walls),
                       "p50": _stats_of(metric_frame([{"w": w} for w in walls], ["w"]),
                                        ())["w"]["p50"],
                       "max": max(walls) if walls else None},
        "metrics": _stats_of(metric_frame(rows, keys), bars),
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
                   for s in (STATUS_OK, STATUS_DEGRADED, STATUS_DIVERGED, STATUS_FAILED)},
                "metrics": _stats_of(metric_frame(grows, keys), bars),
                "bars": [_bar_share(b, grows) for b in bars]})
    return out


def _num(v) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return float("nan")
    return float(v)


def _fmt(v) -> str:
    from ..report import fmt
    return fmt(float(v)) if isinstance(v, (int, float)) and not isinstance(v, bool) else fmt(v)


def format_summary(s: Mapping, wall_s: Optional[float] = None) -> str:
    """Format the summary as plain text (what the command prints at its end)."""
    head = (f"{s['scenario']}: {s['runs']} runs: {s[STATUS_OK]} ok, "
            + (f"{s[STATUS_DEGRADED]} degraded, " if s.get(STATUS_DEGRADED) else "")
            + f"{s[STATUS_DIVERGED]} diverged, {s[STATUS_FAILED]} failed")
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


def write_summary(out: Path, summary: Mapping, wall_s: Optional[float] = None) -> None:
    """Write ``summary.json`` (non-finite values as null) and ``summary.txt`` into ``out``."""
    out = Path(out)
    (out / SUMMARY_JSON).write_text(json.dumps(_json_safe(summary), indent=2) + "\n")
    (out / SUMMARY_TXT).write_text(format_summary(summary, wall_s) + "\n")
