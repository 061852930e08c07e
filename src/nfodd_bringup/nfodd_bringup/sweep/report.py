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
Figures and the HTML page of ``nfodd sweep`` (the run report's style, figures embedded).

- ``dist_<metric>.png``: distribution of one metric over the sweep's runs, the axis fitted to
  the runs' values, the paper bar marked (shaded where it overlaps the axis, an arrow naming it
  where it lies off it). A metric with one value over all runs gets no histogram: one line of
  the page says the value.
- ``vs_<node.param>.png``: each metric against one swept parameter: every run, and the median.
- ``index.html``: summary, paper-bar shares, percentiles, per-combination table, failures,
  figures and the runs (wide tables scroll sideways).
"""

from __future__ import annotations

import html
import math
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple

from .. import report as R
from ..figures import pyplot
from .bars import Bar, bars_for
from .journal import (STATUS_DEGRADED, STATUS_DIVERGED, STATUS_FAILED, STATUS_OK, TABLE_CSV,
                      TABLE_PARQUET, table_columns)

#: Runs listed in the HTML table (the full table is in runs.csv / runs.parquet).
HTML_MAX_ROWS = 300


def _label(key: str) -> str:
    """Return the metric's label; a run's list-valued metric (events) is a count in a sweep."""
    label = R.LABELS.get(key, key)
    if "(t s:" in label or "(time of" in label:
        label = label.split(" (")[0] + " (count)"
    return label


def _ranges(seeds: Sequence[int]) -> str:
    """Seeds as compact ranges: [1, 2, 3, 7, 9, 10] -> "1-3, 7, 9-10"."""
    out: List[str] = []
    vals = sorted(set(int(x) for x in seeds))
    i = 0
    while i < len(vals):
        j = i
        while j + 1 < len(vals) and vals[j + 1] == vals[j] + 1:
            j += 1
        out.append(f"{vals[i]}" if i == j else f"{vals[i]}-{vals[j]}")
        i = j + 1
    return ", ".join(out)


def _finite(rows: Sequence[Mapping], key: str) -> List[float]:
    out = []
    for r in rows:
        v = r.get(key)
        if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v):
            out.append(float(v))
    return out


def _fit_limits(vals: Sequence[float]) -> Tuple[float, float]:
    """Axis limits around the values (5 % margin; a unit-wide window for a single value)."""
    lo, hi = min(vals), max(vals)
    pad = 0.05 * (hi - lo) if hi > lo else max(abs(lo) * 0.05, 0.5)
    return lo - pad, hi + pad


def _shade_bar(ax, bar: Bar, vertical: bool) -> Optional[str]:
    """
    Mark the paper bar on an axis already fitted to the data, without widening it.

    The part of the bar inside the axis is shaded, an edge inside it drawn dashed. Returns a
    line for the title when the shading would say nothing: the whole axis inside the bar, or
    the bar wholly off the axis (and on which side).
    """
    lims = ax.get_xlim() if vertical else ax.get_ylim()
    lo = bar.lo if bar.lo is not None else -math.inf
    hi = bar.hi if bar.hi is not None else math.inf
    a, b = max(lo, min(lims)), min(hi, max(lims))
    note = None
    if a <= min(lims) and b >= max(lims):
        note = f"all inside the paper bar {bar.text()}"
    elif a < b:
        span = ax.axvspan if vertical else ax.axhspan
        span(a, b, color="tab:green", alpha=0.12, label=f"paper bar: {bar.text()}")
        line = ax.axvline if vertical else ax.axhline
        for v in (bar.lo, bar.hi):
            if v is not None and min(lims) < v < max(lims):
                line(v, color="tab:green", lw=1.0, ls="--")
    else:
        where = ("left" if vertical else "below") if hi <= min(lims) else \
            ("right" if vertical else "above")
        note = f"paper bar {bar.text()}: off the axis, to the {where}" if vertical else \
            f"paper bar {bar.text()}: {where} the axis"
    (ax.set_xlim if vertical else ax.set_ylim)(lims)
    return note


def _safe_name(key: str) -> str:
    return "".join(c if c.isalnum() or c in "._-" else "_" for c in key)


def _save(plt, fig, out: Path, name: str, dpi: int) -> str:
    fig.tight_layout()
    fig.savefig(out / name, dpi=dpi)
    plt.close(fig)
    return name


def constant_metrics(rows: Sequence[Mapping], keys: Sequence[str]) -> Dict[str, float]:
    """Return the metrics whose finite values are all equal over the runs (no histogram)."""
    out = {}
    for k in keys:
        vals = _finite(rows, k)
        if vals and max(vals) == min(vals):
            out[k] = vals[0]
    return out


def _distribution(plt, out: Path, rows: Sequence[Mapping], key: str, bars: Mapping[str, Bar]
                  ) -> Optional[Tuple[str, str]]:
    """``dist_<metric>.png``: the histogram of one metric, axis fitted to it, its bar marked."""
    vals = _finite(rows, key)
    if not vals or max(vals) == min(vals):
        return None  # nothing to draw: write_sweep_report says the one value in a line
    fig, ax = plt.subplots(figsize=(6.4, 3.4))
    lims = _fit_limits(vals)
    bins = min(40, max(5, int(math.sqrt(len(vals))) * 2))
    if all(float(v).is_integer() for v in vals) and max(vals) - min(vals) < 40:
        # counts: one bar per integer
        bins = [x - 0.5 for x in range(int(min(vals)), int(max(vals)) + 2)]
        lims = (min(lims[0], bins[0]), max(lims[1], bins[-1]))
    ax.hist(vals, bins=bins, range=None if isinstance(bins, list) else (min(vals), max(vals)),
            color="tab:blue", alpha=0.8)
    ax.set_xlim(lims)
    note = _shade_bar(ax, bars[key], vertical=True) if key in bars else None
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7, loc="upper left", framealpha=0.9)
    ax.set_xlabel(_label(key))
    ax.set_ylabel("runs")
    ax.yaxis.get_major_locator().set_params(integer=True)
    ax.set_title(f"{key}: {len(vals)} of {len(rows)} runs finite"
                 + (f"\n{note}" if note else ""), fontsize=9)
    name = _save(plt, fig, out, f"dist_{_safe_name(key)}.png", dpi=90)
    return name, (f"distribution of {_label(key)} over the runs"
                  + (f"; green: the paper bar ({bars[key].paper})" if key in bars else ""))


def _against(plt, out: Path, rows: Sequence[Mapping], pk: str, metric_keys: Sequence[str],
             bars: Mapping[str, Bar]) -> Optional[Tuple[str, str]]:
    """``vs_<node.param>.png``: every metric against one swept parameter, runs and median."""
    xs_all = [r.get(pk) for r in rows]
    numeric = all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in xs_all)
    levels = sorted(set(xs_all), key=lambda v: (float(v) if numeric else str(v)))
    # a metric equal on every run is one line of the page, not a flat panel
    keys = [k for k in metric_keys if _finite(rows, k) and k not in constant_metrics(rows, [k])]
    if not keys:
        return None
    ncol = 3 if len(keys) > 4 else max(1, len(keys))
    nrow = math.ceil(len(keys) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.0 * ncol, 2.8 * nrow), squeeze=False)
    for ax, key in zip(axes.ravel(), keys):
        pos = {lv: (float(lv) if numeric else i) for i, lv in enumerate(levels)}
        pts = [(pos[r.get(pk)], float(r[key])) for r in rows
               if isinstance(r.get(key), (int, float)) and math.isfinite(float(r[key]))]
        if pts:
            ax.plot([p[0] for p in pts], [p[1] for p in pts], "o", ms=3, alpha=0.5,
                    color="tab:blue")
        med = []
        for lv in levels:
            v = _finite([r for r in rows if r.get(pk) == lv], key)
            if v:
                v.sort()
                med.append((pos[lv], v[len(v) // 2] if len(v) % 2 else
                            0.5 * (v[len(v) // 2 - 1] + v[len(v) // 2])))
        if med:
            ax.plot([m[0] for m in med], [m[1] for m in med], "-", color="tab:red",
                    lw=1.2, label="median")
        vals = [p[1] for p in pts]
        if vals:
            ax.set_ylim(_fit_limits(vals))
        note = _shade_bar(ax, bars[key], vertical=False) if key in bars else None
        if not numeric:
            ax.set_xticks(list(range(len(levels))), [str(v) for v in levels])
        elif len(levels) <= 8:
            # ticks at the swept values only: evenly spaced ticks between them overlap
            ax.set_xticks([float(v) for v in levels], [f"{float(v):g}" for v in levels])
        ax.set_title(_label(key) + (f"\n{note}" if note else ""), fontsize=8)
        ax.tick_params(labelsize=7)
        ax.set_xlabel(pk, fontsize=7)
    for ax in axes.ravel()[len(keys):]:
        ax.set_visible(False)
    name = _save(plt, fig, out, f"vs_{_safe_name(pk)}.png", dpi=80)
    return name, (f"every metric against {pk}: each run (dots) and the median per "
                  "value (red); shaded: the paper bar")


def make_figures(out: Path, rows: Sequence[Mapping], metric_keys: Sequence[str],
                 param_keys: Sequence[str], paper_experiment: Optional[str]
                 ) -> List[Tuple[str, str]]:
    """Write the PNGs; returns (file name, caption) pairs."""
    plt = pyplot()
    bars = {b.metric: b for b in bars_for(paper_experiment)}
    figs = [_distribution(plt, out, rows, key, bars) for key in metric_keys]
    figs += [_against(plt, out, rows, pk, metric_keys, bars) for pk in param_keys]
    return [f for f in figs if f is not None]


#: Columns that hold counts or identifiers: printed as integers ("3", never "3.00").
INTEGER_COLUMNS = ("seed", "n", "runs", "ok")


def _values(v: Any) -> str:
    return ", ".join(str(x) for x in v) if isinstance(v, (list, tuple)) else str(v)


def _f(v: Any, integer: bool = False) -> str:
    if isinstance(v, bool) or v is None:
        return "-" if v is None else str(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if integer and v.is_integer():
            return str(int(v))
        return R.fmt(v)
    return str(v)


def _is_count(key: str, values: Sequence[Any]) -> bool:
    """Tell whether a column holds whole numbers that count (samples, actions, reloads, seeds)."""
    fin = [v for v in values if isinstance(v, (int, float)) and not isinstance(v, bool)
           and math.isfinite(v)]
    counting = (key in INTEGER_COLUMNS or "samples" in key
                or key.endswith(("_count", "_reloads", "_actions", "_transitions")))
    return bool(fin) and counting and all(float(v).is_integer() for v in fin)


def write_sweep_report(out: Path, plan, rows: Sequence[Mapping], summary: Mapping) -> Path:
    """index.html + PNGs for a finished sweep."""
    out = Path(out)
    params = list(plan.sets)
    swept = plan.swept
    mkeys = list(summary["metrics"])
    figs = make_figures(out, rows, mkeys, swept, plan.paper_experiment)
    e = html.escape
    title = f"nfodd sweep: {plan.scenario}"
    p = [f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>{e(title)}</title>"
         f"<style>{R.CSS}</style></head><body><h1>{e(title)}</h1>"]
    sw = summary.get("sweep_wall_s")
    p.append(f"<p>{summary['runs']} runs ({len(plan.seeds)} seeds x {plan.combinations} "
             f"parameter combinations, {plan.duration_s:g} s simulated each): "
             f"<b>{summary[STATUS_OK]} ok</b>, "
             + (f"{summary[STATUS_DEGRADED]} degraded, " if summary.get(STATUS_DEGRADED) else "")
             + f"{summary[STATUS_DIVERGED]} diverged, {summary[STATUS_FAILED]} failed. "
             f"Sum of run wall times {summary['run_wall_s']['sum']:.1f} s"
             + (f"; this invocation took {sw:.1f} s." if sw is not None else ".")
             + f" Table: <code>{TABLE_PARQUET}</code>, <code>{TABLE_CSV}</code>.</p>")
    if summary["bars"]:
        p.append("<h2>Paper bars: share of runs that meet each</h2><div class='scroll'><table>"
                 "<tr><th>bar</th>"
                 "<th>paper</th><th>runs meeting it</th><th>share</th></tr>")
        for b in summary["bars"]:
            share = "-" if b["share"] is None else f"{100 * b['share']:.0f} %"
            p.append(f"<tr><td><code>{e(b['bar'])}</code></td><td>{e(b['paper'])}</td>"
                     f"<td class='num'>{b['met']} / {b['runs']}</td><td class='num'>{share}</td>"
                     "</tr>")
        p.append("</table></div><p>A failed run meets no bar. Bars: "
                 f"<code>{e(summary['bars_defined_in'])}</code>.</p>")
    counts = {k for k in mkeys if _is_count(k, [r.get(k) for r in rows])}
    p.append("<h2>Metrics over the runs</h2><div class='scroll'><table><tr><th>metric</th>"
             "<th>key</th><th>n</th><th>p5</th><th>p50</th><th>p95</th><th>worst</th></tr>")
    for k, m in summary["metrics"].items():
        p.append(f"<tr><td>{e(_label(k))}</td><td><code>{e(k)}</code></td>"
                 f"<td class='num'>{m['n']}</td>"
                 + "".join(f"<td class='num'>{e(_f(m[c], k in counts))}</td>"
                           for c in ("p5", "p50", "p95", "worst"))
                 + "</tr>")
    p.append("</table></div>")
    same = constant_metrics(rows, mkeys)
    if same:
        p.append("<p>The same on every run (no histogram below):</p><ul>")
        for k, v in same.items():
            n = len(_finite(rows, k))
            p.append(f"<li>{e(_label(k))} (<code>{e(k)}</code>): <b>{e(_f(v, k in counts))}</b> "
                     f"on all {n} runs with a value</li>")
        p.append("</ul>")
    if summary.get("groups"):
        p.append("<h2>Per parameter combination (median; bars met)</h2><div class='scroll'>"
                 "<table><tr>"
                 + "".join(f"<th>{e(k)}</th>" for k in swept)
                 + "<th>runs</th><th>ok</th>"
                 + "".join(f"<th>{e(b['metric'])} (bar)</th>" for b in summary["bars"])
                 + "".join(f"<th>{e(k)} p50</th>" for k in mkeys[:6]) + "</tr>")
        for g in summary["groups"]:
            p.append("<tr>" + "".join(f"<td>{e(_f(g['params'][k]))}</td>" for k in swept)
                     + f"<td class='num'>{g['runs']}</td><td class='num'>{g[STATUS_OK]}</td>"
                     + "".join(f"<td class='num'>{b['met']}/{b['runs']}</td>" for b in g["bars"])
                     + "".join(f"<td class='num'>{e(_f(g['metrics'][k]['p50'], k in counts))}"
                               "</td>" for k in mkeys[:6]) + "</tr>")
        p.append("</table></div>")
    if summary["failures"]:
        p.append(f"<h2>Runs not ok ({len(summary['failures'])})</h2><ul>")
        for f in summary["failures"][:100]:
            pv = " ".join(f"{k}={v}" for k, v in f["params"].items())
            p.append(f"<li><code>{e(f['run_id'])}</code> seed {f['seed']} {e(pv)}: "
                     f"<b>{e(f['status'])}</b>: {e(f['error'])}</li>")
        p.append("</ul>")
    p.append("<h2>Figures</h2><div class='grid'>")
    p += [R.figure_html(out, fname, caption) for fname, caption in figs
          if fname.startswith("dist_")]
    p.append("</div>")
    p += [R.figure_html(out, fname, caption) for fname, caption in figs
          if not fname.startswith("dist_")]
    cols = [c for c in table_columns(rows, params) if c not in ("scenario", "worker", "warnings")]
    p.append(f"<h2>Runs</h2><p>{min(len(rows), HTML_MAX_ROWS)} of {len(rows)} shown; all in "
             f"<code>{TABLE_CSV}</code>.</p><div class='scroll'><table><tr>"
             + "".join(f"<th>{e(c)}</th>" for c in cols) + "</tr>")
    whole = {c for c in cols if _is_count(c, [r.get(c) for r in rows])}
    for r in rows[:HTML_MAX_ROWS]:
        p.append("<tr>" + "".join(f"<td class='num'>{e(_f(r.get(c), c in whole))}</td>"
                                  for c in cols) + "</tr>")
    p.append("</table></div>")
    p.append("<h2>Sweep</h2><div class='scroll'><table>"
             f"<tr><td>scenario</td><td><code>{e(str(plan.scenario))}</code></td></tr>"
             f"<tr><td>seeds ({len(plan.seeds)})</td><td>{e(_ranges(plan.seeds))}</td></tr>"
             + "".join(f"<tr><td><code>{e(str(k))}</code></td><td>{e(_values(v))}</td></tr>"
                       for k, v in plan.sets.items())
             + f"<tr><td>simulated duration</td><td>{plan.duration_s:g} s</td></tr>"
             "</table></div>")
    p.append("</body></html>")
    return R.write_page(out, p)
