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
Paper reference values, the paper-vs-run table and the HTML report of ``nfodd analyse``.

The figures are ``figures.py``'s; the HTML page is self-contained (figures embedded).

The paper's values are keyed by :attr:`AnalysisSpec.paper_experiment`: the paper experiment a
run's parameters reproduce (setpoint, stroke, disk deformation), whatever its scenario is called.
"""

from __future__ import annotations

import base64
import html
import json
import math
import os
import textwrap
from pathlib import Path
from typing import Dict, List, Mapping, Optional, Sequence, Tuple

from .analysis_spec import AnalysisSpec

# ---------------------------------------------------------------------------------------------
# paper values (section 4): key -> (value or None, text)

PAPER: Dict[str, Dict[str, Tuple[Optional[float], str]]] = {
    "tracking": {
        "tracking_error_peak_nm": (50.0, "±50 nm"),
        "disk_deformation_pp_nm": (2000.0, "2 um"),
        "tracking_error_pct": (5.0, "5 % of 2 um"),
    },
    "hysteresis-50um": {
        "hysteresis_width_open_pct": (15.0, "15 % (50 um loop, open)"),
        "hysteresis_reduction_pct": (90.0, "90 %"),
    },
    "hysteresis-5um": {
        "hysteresis_reduction_pct": (None, "loop shrinks to a straight line"),
    },
    "flying-height-1650": {
        "setpoint_nm": (1650.0, "1650"),
        "fh_mean_before_nm": (2250.0, "2250 ((3000+1500)/2)"),
        "fh_midrange_before_nm": (2250.0, "2250"),
        "fh_pp_before_nm": (1500.0, "1500 (3000..1500)"),
        "fh_mean_after_nm": (1650.0, "1650 ((1900+1400)/2)"),
        "fh_midrange_after_nm": (1650.0, "1650"),
        "fh_pp_after_nm": (500.0, "500 (1900..1400)"),
        "fh_variation_reduction_pct": (67.0, "67 %"),
        "fh_mean_error_after_nm": (0.0, "0"),
        "convergence_time_s": (3.0, "3 s (on at 6 s, converged by 9 s)"),
    },
    "flying-height-800": {
        "setpoint_nm": (800.0, "800"),
        "fh_mean_before_nm": (1950.0, "1950 ((2800+1100)/2)"),
        "fh_midrange_before_nm": (1950.0, "1950"),
        "fh_pp_before_nm": (1700.0, "1700 (2800..1100)"),
        "fh_mean_after_nm": (800.0, "800 ((1100+500)/2)"),
        "fh_midrange_after_nm": (800.0, "800"),
        "fh_pp_after_nm": (600.0, "600 (1100..500)"),
        "fh_variation_reduction_pct": (65.0, "65 %"),
        "fh_mean_error_after_nm": (0.0, "0"),
    },
}

LABELS = {
    "tracking_error_peak_nm": "tracking error peak (system error, nm)",
    "tracking_error_rms_nm": "tracking error rms after convergence (nm)",
    "tracking_error_vs_disk_peak_nm": "head-vs-disk error peak, gap removed (nm)",
    "disk_deformation_pp_nm": "disk deformation peak-to-peak (nm)",
    "tracking_error_pct": "tracking error / disk deformation (%)",
    "hysteresis_width_open_pct": "hysteresis loop width, open loop (%)",
    "hysteresis_width_aic_pct": "hysteresis loop width, with AIC (%)",
    "hysteresis_reduction_pct": "hysteresis reduction (%)",
    "setpoint_nm": "flying-height setpoint (nm)",
    "fh_mean_before_nm": "flying height mean, before (nm)",
    "fh_midrange_before_nm": "flying height (max+min)/2, before (nm)",
    "fh_pp_before_nm": "flying height peak-to-peak, before (nm)",
    "fh_mean_after_nm": "flying height mean, after (nm)",
    "fh_midrange_after_nm": "flying height (max+min)/2, after (nm)",
    "fh_pp_after_nm": "flying height peak-to-peak, after (nm)",
    "fh_variation_reduction_pct": "flying-height variation reduction (%)",
    "fh_mean_error_after_nm": "mean flying-height error after (nm)",
    "convergence_time_s": "convergence time after control start (s)",
    "fh_measured_minus_true_after_nm": "measured (LDV) minus true flying height, after (nm)",
    "landed_samples_before_takeoff": "samples on the disk before take-off (landed, spin-up)",
    "model_error_db": "modelling error at end of identification (dB)",
    "model_error_db_end": "modelling error at end of run (dB)",
    "supervisor_final_state": "safety supervisor state at the end",
    "supervisor_transitions": "safety supervisor transitions (time of the new state)",
    "supervisor_reloads": "safety supervisor reloads after a near-contact retract",
    "time_to_safe_state_s": "time from fault detection to parked head (s)",
    "contact_samples_after_takeoff": "samples in contact after take-off",
    "setpoint_changes": "accepted setpoint changes (steps)",
    "setpoint_steps": "setpoint step",
    "accepted_setpoints": "accepted setpoints (t s: nm, source)",
    "control_enabled_changes": "control_enabled (t s: state, source)",
    "aic_guard_actions": "AIC divergence guard actions (t s: loop action)",
    "aic_final_state": "AIC controller guard at the end (off: degraded)",
}


def fmt(v) -> str:
    """Format a metric value for the table: 3 significant digits, no more than needed."""
    if v is None:
        return "-"
    if isinstance(v, float):
        if math.isnan(v):
            return "NaN"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        if abs(v) >= 100:
            return f"{v:.0f}"
        if abs(v) >= 10:
            return f"{v:.1f}"
        return f"{v:.3g}" if abs(v) < 1e-2 and v != 0 else f"{v:.2f}"
    return str(v)


NOT_CONVERGED = "not converged"


def fmt_metric(key: str, v) -> str:
    """
    Return fmt(v), except for the keys that read better otherwise.

    A NaN (or JSON null) convergence time reads "not converged", the supervisor transitions
    "t s state; ...", a missing time to safe state "not parked".
    """
    if key == "convergence_time_s" and (v is None or (isinstance(v, float) and math.isnan(v))):
        return NOT_CONVERGED
    if key == "supervisor_transitions":
        return "; ".join(f"{t['t_s']:.4f} s {t['state']}" for t in v) if v else "none"
    if key == "time_to_safe_state_s" and (v is None or (isinstance(v, float) and math.isnan(v))):
        return "not parked"
    if key == "time_to_safe_state_s":
        return f"{v:.4f}"
    if key == "accepted_setpoints":
        return "; ".join(f"{e['t_s']:.4f} s: {e['setpoint_nm']:g} nm ({e['source']})"
                         for e in v) if v else "none"
    if key == "control_enabled_changes":
        return "; ".join(f"{e['t_s']:.4f} s: {'on' if e['enabled'] else 'off'} ({e['source']})"
                         for e in v) if v else "none"
    if key == "aic_guard_actions":
        return "; ".join(f"{a['t_s']:.4f} s: {a['loop']} {a['action']}" for a in v) \
            if v else "none"
    if is_count_key(key) and isinstance(v, float) and math.isfinite(v) and v.is_integer():
        return f"{v:.0f}"
    return fmt(v)


#: Metrics that count (samples, changes, reloads, actions): printed as integers, "7" not "7.00".
COUNT_KEYS = ("setpoint_changes", "supervisor_reloads", "aic_guard_actions", "steps_not_settled")


def is_count_key(key: str) -> bool:
    """Return whether a metric key names a count (``*_samples*`` and :data:`COUNT_KEYS`)."""
    return key in COUNT_KEYS or "_samples" in key or key.endswith("_count")


def metrics_rows(spec: AnalysisSpec, metrics: Mapping, extra: Optional[Mapping] = None
                 ) -> List[Tuple[str, str, str, str]]:
    """
    Rows (key, label, paper, this run): the paper's metrics first, then the rest.

    Each setpoint step is a row of its own; every metric that was not computed is a row
    "not computed: why" (from ``_missing``).
    """
    from .steps import format_step
    paper = PAPER.get(spec.paper_experiment or "", {})
    why = not_computed(metrics)
    rows = []
    keys = [k for k in paper] + [k for k in metrics if not k.startswith("_") and k not in paper]
    for k in keys:
        pv = paper.get(k)
        if k == "setpoint_steps" and k in metrics:
            for i, st in enumerate(metrics[k], start=1):
                rows.append((k, f"setpoint step {i}", "", format_step(st)))
            continue
        if k in metrics:
            run = fmt_metric(k, metrics[k])
        else:
            run = f"not computed: {why[k]}" if k in why else "not computed"
        rows.append((k, LABELS.get(k, k), pv[1] if pv else "", run))
    shown = {r[0] for r in rows}
    for k, reason in why.items():
        if k not in shown and k not in metrics:
            rows.append((k, LABELS.get(k, k), "", f"not computed: {reason}"))
    for k, (label, ptxt, run) in (extra or {}).items():
        rows.append((k, label, ptxt, run))
    return rows


def not_computed(metrics: Mapping) -> dict:
    """``_missing`` lines ("key, key: why") as key -> why."""
    out: dict = {}
    for line in metrics.get("_missing", []) or []:
        keys, _, reason = str(line).partition(": ")
        for k in keys.split(", "):
            out.setdefault(k.strip(), reason)
    return out


#: Width of the plain-text metrics table (a terminal's 120 columns); long cells wrap.
TABLE_COLUMNS = 120
#: The paper column never takes more than this; the run column gets the rest.
PAPER_COLUMN_MAX = 24
#: The metrics whose value is a list of events ("; "-separated, :func:`fmt_metric`): one too
#: long for its cell is listed below the table, one entry a line.
LIST_METRICS = ("supervisor_transitions", "accepted_setpoints", "control_enabled_changes",
                "aic_guard_actions")


def format_table(rows: Sequence[Tuple[str, str, str, str]],
                 columns: int = TABLE_COLUMNS) -> str:
    """
    Format the rows as a plain-text table: metric | paper | this run, at most ``columns`` wide.

    A cell longer than its column wraps at spaces onto continuation lines whose other cells
    are blank, so a long verdict stays in its row and the table fits a terminal. A list
    metric (:data:`LIST_METRICS`) too long for its cell says how many entries it has and is
    listed below the table, one entry a line.
    """
    head = ("metric", "paper", "this run")
    body = [(r[1], r[2] or "-", r[3]) for r in rows]
    w0 = max(len(x[0]) for x in [head] + body)
    w1 = min(max(len(x[1]) for x in [head] + body), PAPER_COLUMN_MAX)
    w2 = max(columns - w0 - w1 - 6, 24)
    lists = []
    for i, (r, (label, paper, run)) in enumerate(zip(rows, body)):
        if r[0] in LIST_METRICS and len(run) > w2 and "; " in run:
            entries = run.split("; ")
            lists.append((label, entries))
            body[i] = (label, paper, f"{len(entries)} entries, listed below")
    w2 = min(w2, max(len(x[2]) for x in [head] + body))
    w = (w0, w1, w2)

    def lines(row):
        cells = [textwrap.wrap(c, n, break_on_hyphens=False) or [""] for c, n in zip(row, w)]
        for i in range(max(len(c) for c in cells)):
            yield " | ".join((c[i] if i < len(c) else "").ljust(n)
                             for c, n in zip(cells, w)).rstrip()

    out = list(lines(head)) + ["-+-".join("-" * n for n in w)]
    for r in body:
        out += lines(r)
    for label, entries in lists:
        out += ["", f"{label}:"]
        for e in entries:
            out += textwrap.wrap(e, columns, initial_indent="  ", subsequent_indent="    ",
                                 break_on_hyphens=False)
    return "\n".join(out)


# ---------------------------------------------------------------------------------------------
# HTML

CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;max-width:1100px;\
margin:2em auto;
padding:0 1em;color:#222;line-height:1.4}
h1{font-size:1.6em}h2{font-size:1.25em;\
border-bottom:1px solid #ddd;padding-bottom:.2em;margin-top:1.6em}
table{border-collapse:collapse;margin:.5em 0}\
td,th{border:1px solid #ccc;padding:.25em .6em;text-align:left;
font-size:.92em}th{background:#f3f3f3}td.num{text-align:right;font-variant-numeric:tabular-nums}
.warn{background:#fff4e5;border-left:4px solid #f0a020;padding:.4em .8em;margin:.3em 0}
figure{margin:1.2em 0}figure img{max-width:100%;border:1px solid #eee}\
figcaption{color:#555;font-size:.9em}
pre{background:#f7f7f7;padding:.6em;overflow-x:auto;font-size:.85em;max-height:30em}
.scroll{overflow-x:auto;max-width:100%}.scroll table{margin:0}
details{margin:.4em 0}summary{cursor:pointer;color:#333}
details pre{white-space:pre-wrap;overflow-wrap:anywhere}
td.val{max-width:60em;overflow-wrap:anywhere}
.grid{display:grid;grid-template-columns:repeat(auto-fill,minmax(480px,1fr));gap:0 1.2em}
"""


def scroll(table_html: str) -> str:
    """Wrap a table so that a table wider than the page scrolls sideways instead of overflowing."""
    return f"<div class='scroll'>{table_html}</div>"


def _json_shape(v) -> Optional[str]:
    """Describe a JSON object or array in one line ("keys a, b (400 values each)")."""
    if isinstance(v, dict):
        parts = []
        for k, x in list(v.items())[:8]:
            parts.append(f"{k} ({len(x)} values)" if isinstance(x, list) else str(k))
        more = f", ... {len(v) - 8} more" if len(v) > 8 else ""
        return f"JSON object: {', '.join(parts)}{more}"
    if isinstance(v, list):
        return f"JSON array of {len(v)}"
    return None


#: A value longer than this is folded (``<details>``): its summary says what it is.
FOLD_CHARS = 160


def value_html(v) -> str:
    """
    One value of the run information table: short values as they are, long ones folded.

    A long JSON value is summarised by its shape and shown indented when unfolded; any other
    long text by its first characters and its length.
    """
    e = html.escape
    text = v if isinstance(v, str) else json.dumps(v, default=str)
    if len(text) <= FOLD_CHARS:
        return e(text)
    try:
        parsed = json.loads(text)
    except (ValueError, TypeError):
        parsed = None
    shape = _json_shape(parsed) if parsed is not None else None
    if shape is not None:
        body = ("\n".join(f"{k}: {json.dumps(x, default=str)}" for k, x in parsed.items())
                if isinstance(parsed, dict) else json.dumps(parsed, default=str))
        if len(body) > 20000:
            body = body[:20000] + f"\n... ({len(body)} characters in all)"
        return (f"<details><summary>{e(shape)}; {len(text)} characters</summary>"
                f"<pre>{e(body)}</pre></details>")
    return (f"<details><summary>{e(text[:100])}... ({len(text)} characters)</summary>"
            f"<pre>{e(text)}</pre></details>")


def figure_html(out_dir: Path, fname: str, caption: str) -> str:
    """Return one ``<figure>``: the PNG ``out_dir/fname`` embedded as a data URI, captioned."""
    e = html.escape
    b64 = base64.b64encode((Path(out_dir) / fname).read_bytes()).decode("ascii")
    return (f"<figure><img alt='{e(fname)}' src='data:image/png;base64,{b64}'>"
            f"<figcaption><b>{e(fname)}</b>: {e(caption)}</figcaption></figure>")


def write_page(out_dir: Path, parts: Sequence[str]) -> Path:
    """Write ``out_dir/index.html``, one part a line, replacing it atomically; return its path."""
    path = Path(out_dir) / "index.html"
    tmp = path.with_name("index.html.tmp")
    tmp.write_text("\n".join(parts), encoding="utf-8")
    os.replace(tmp, path)
    return path


def write_html(out_dir: Path, *, title: str, rows, figures: Sequence[Tuple[str, str]],
               spec: AnalysisSpec, bag_info: Mapping, topics: Sequence[Tuple[str, str, int]],
               warnings: Sequence[str], notes: Sequence[str], custom_data: Mapping) -> Path:
    """One self-contained index.html (figures embedded as base64 PNG data URIs)."""
    out_dir = Path(out_dir)
    e = html.escape
    parts = [f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>{e(title)}"
             f"</title><style>{CSS}</style></head><body><h1>{e(title)}</h1>"]
    if warnings:
        parts.append("<h2>Warnings</h2>")
        parts += [f"<div class='warn'>{e(w)}</div>" for w in warnings]
    parts.append("<h2>Metrics: paper vs this run</h2><div class='scroll'><table><tr>"
                 "<th>metric</th><th>key</th><th>paper</th><th>this run</th></tr>")
    for key, label, paper, run in rows:
        parts.append(f"<tr><td>{e(label)}</td><td><code>{e(key)}</code></td><td>{e(paper or '-')}"
                     f"</td><td class='num val'>{e(run)}</td></tr>")
    parts.append("</table></div>")
    if notes:
        parts.append("<h2>Not computed / not plotted</h2><ul>")
        parts += [f"<li>{e(n)}</li>" for n in notes]
        parts.append("</ul>")
    parts.append("<h2>Figures</h2>")
    parts += [figure_html(out_dir, fname, caption) for fname, caption in figures]
    shown = dict(spec.to_dict(), windows=spec.resolved_windows(),
                 paper_experiment=spec.paper_experiment)
    parts.append("<h2>Analysis parameters (from the scenario)</h2><details><summary>"
                 f"{len(shown)} parameters: the run's kind, windows and setpoint</summary><pre>"
                 + e(json.dumps(shown, indent=2, sort_keys=True, default=str))
                 + "</pre></details>")
    if custom_data:
        parts.append("<h2>Run information</h2><details open><summary>what the bag records about "
                     f"the run (its custom_data, {len(custom_data)} entries)</summary>"
                     "<div class='scroll'><table><tr><th>entry</th><th>value</th></tr>")
        for k, v in sorted(custom_data.items()):
            parts.append(f"<tr><td><code>{e(k)}</code></td><td class='val'>{value_html(v)}</td>"
                         "</tr>")
        parts.append("</table></div></details>")
    parts.append("<h2>Bag</h2><div class='scroll'><table>")
    for k, v in bag_info.items():
        parts.append(f"<tr><td>{e(str(k))}</td><td>{e(str(v))}</td></tr>")
    parts.append("</table></div><div class='scroll'><table><tr><th>topic</th><th>type</th>"
                 "<th>messages</th></tr>")
    for name, typ, cnt in topics:
        parts.append(f"<tr><td><code>{e(name)}</code></td><td>{e(typ)}</td>"
                     f"<td class='num'>{cnt}</td></tr>")
    parts.append("</table></div></body></html>")
    return write_page(out_dir, parts)
