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
``nfodd analyse <bag>``: the paper's metrics of a recorded run.

Optionally also figures and an HTML report.

Exit codes: 0 success (warnings possible), 2 the bag cannot be analysed (missing, empty,
corrupt, not an MCAP bag, or without any of the graph's per-sample topics) or bad arguments.
Errors are one line, ``error: ...``, on stderr; a truncated bag is analysed up to its last
complete chunk with a ``warning: ...`` line.

Partial and late bags (``ros2 bag record`` of some topics, started mid-run): each per-sample
topic is placed at the samples its log times give (:func:`place_samples`: log time k x 100 us is
sample k), what can be computed is, and every metric that cannot is one ``not computed: why``
line in the table, in the JSON (``not_computed``: key -> why) and in the report.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np

from nfodd_common import constants as C
from nfodd_common import topics as T
from nfodd_common.params import ConfigError

from . import bag as bagmod
from .analysis_spec import (AFTER_WINDOW_FROM_CONTROL_S, BEFORE_WINDOW_FROM_CONTROL_S,
                            TAKEOFF_ZOOM_S, TRACKING_WINDOW_FROM_CONTROL_S, AnalysisSpec,
                            MetricsError, analysis_spec)
from .bag import BagError, msgtypes, read_bag
from .metrics import json_safe
from .progress import Progress
from .recording import KEY_SCENARIO_FULL
from .scenarios import SCENARIOS, Scenario, load_scenario
from .verdict import RunRecord, judge

#: Topics without which a scenario's headline metrics cannot be computed.
REQUIRED_TOPICS = {
    "tracking": [T.AIC_SYSTEM_ERROR_NM, T.LDV_DISK_NM],
    "hysteresis": [T.LDV_SLIDER_NM, T.AIC_COMMAND_NM],
    "flying_height": [T.LDV_FLYING_HEIGHT_NM],
}

#: The per-sample topics the metrics and figures of each kind read (the other per-sample
#: topics of a bag are not loaded: a long bag's analysis holds what it uses;
#: tests/test_analyse.py checks the metrics from these are those from every topic).
_COMMON_TOPICS = (T.LDV_FLYING_HEIGHT_NM, T.PLANT_FLYING_HEIGHT_NM, T.PLANT_SUPERVISOR_STATE,
                  T.AIC_MODEL_ERROR_NM, T.LDV_SLIDER_NM, T.LDV_VALIDITY)
ANALYSIS_TOPICS = {
    "flying_height": _COMMON_TOPICS,
    "tracking": _COMMON_TOPICS + (T.AIC_SYSTEM_ERROR_NM, T.LDV_DISK_NM, T.SPINDLE_INDEX),
    "hysteresis": _COMMON_TOPICS + (T.PZT_DRIVE, T.AIC_COMMAND_NM),
}


def topics_not_read(kind: str) -> set:
    """Return the per-sample topics an analysis of this kind does not read (``exclude=``)."""
    return set(T.PER_SAMPLE_TOPICS) - set(ANALYSIS_TOPICS[kind])


_SCENARIO_KEYS = (bagmod.KEY_SCENARIO, "scenario_name")
_PARAM_KEYS = (bagmod.KEY_SCENARIO_PARAMS, "scenario_parameters", "parameters")


class AnalyseError(Exception):
    """A one-line user error of the analysis."""


def _rel(w) -> str:
    return f"{w[0]:+g} .. {w[1]:+g} s"


def build_parser(prog: str = "nfodd analyse") -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=prog,
        description="Compute the paper's figures of merit from a recorded nfodd bag (a rosbag2 "
                    "directory or its .mcap file), print them next to the paper's values, and "
                    "optionally write them as JSON and as an HTML report with figures.",
        epilog="Windows are in seconds of simulated time; the defaults follow from the "
               "scenario's phase times as the paper's do from its (fig. 10: 2.45-2.5 s; fig. "
               "14/15: 5-5.1 s and 9-9.1 s; fig. 13: 0.25-0.35 s and 2-2.1 s). "
               "Every accepted setpoint change (/nfodd/aic/setpoint) is a step with its settling "
               "time (one-revolution mean within 5 % of the step) and overshoot. A bag that "
               "starts late or holds only some topics (ros2 bag record --use-sim-time) is "
               "analysed over what it holds; each metric it cannot give is listed with why. "
               "Exit status: 0 ok, 2 error.")
    p.add_argument("bag", help="bag directory (with metadata.yaml) or .mcap file")
    p.add_argument("--scenario", metavar="NAME|FILE",
                   help=f"the run's scenario ({', '.join(SCENARIOS)}, or its parameter .yaml "
                        f"file); default: the one recorded in the bag")
    p.add_argument("--json", metavar="FILE", help='write {"scenario": NAME, "metrics": {...}}')
    rep = p.add_mutually_exclusive_group()
    rep.add_argument("--report", metavar="DIR", help="write PNG figures and index.html to DIR")
    rep.add_argument("--no-report", action="store_true",
                     help="no figures or HTML, the table (and --json) only: the default "
                          "without --report, as 'nfodd run --no-report'")
    w = p.add_argument_group("windows and timing (override the bag's scenario parameters)")
    w.add_argument("--before", nargs=2, type=float, metavar=("A", "B"),
                   help=f"flying height 'before' window (default: control start "
                        f"{_rel(BEFORE_WINDOW_FROM_CONTROL_S)})")
    w.add_argument("--after", nargs=2, type=float, metavar=("A", "B"),
                   help=f"flying height 'after' window (default: control start "
                        f"{_rel(AFTER_WINDOW_FROM_CONTROL_S)})")
    w.add_argument("--tracking-window", nargs=2, type=float, metavar=("A", "B"),
                   help=f"tracking-error peak window (default: control start "
                        f"{_rel(TRACKING_WINDOW_FROM_CONTROL_S)})")
    w.add_argument("--open-window", nargs=2, type=float, metavar=("A", "B"),
                   help="hysteresis open-loop window (default: the scenario's open-loop phase)")
    w.add_argument("--aic-window", nargs=2, type=float, metavar=("A", "B"),
                   help="hysteresis AIC window (default: last 1 s of control, outside the "
                        "open-loop phase)")
    w.add_argument("--zoom", nargs=2, type=float, metavar=("A", "B"),
                   help="tracking zoom figure (default: the tracking window)")
    w.add_argument("--takeoff-zoom", nargs=2, type=float, metavar=("A", "B"),
                   help=f"free-flying zoom (a) (default {TAKEOFF_ZOOM_S[0]:g} "
                        f"{TAKEOFF_ZOOM_S[1]:g})")
    w.add_argument("--free-zoom", nargs=2, type=float, metavar=("A", "B"),
                   help="free-flying zoom (b) (default: identification end + 0 .. 0.1 s)")
    w.add_argument("--control-start", type=float, metavar="S", help="control start time (s)")
    w.add_argument("--identification-end", type=float, metavar="S",
                   help="end of identification (s)")
    w.add_argument("--setpoint", type=float, metavar="NM", help="flying-height setpoint (nm)")
    p.add_argument("--quiet", action="store_true", help="do not print the table")
    p.add_argument("--debug", action="store_true", help="show tracebacks of unexpected errors")
    return p


def _spec_from_scenario(scn: Scenario) -> AnalysisSpec:
    try:
        return analysis_spec(scn)
    except (ConfigError, MetricsError) as e:
        raise AnalyseError(f"scenario '{scn.name}': {e}") from None


def _bag_params(custom: dict) -> Optional[dict]:
    for k in _PARAM_KEYS:
        if custom.get(k):
            try:
                params = json.loads(custom[k])
            except ValueError:
                raise AnalyseError(f"custom_data '{k}' is not valid JSON") from None
            return params if isinstance(params, dict) else None
    return None


def spec_for_bag(custom: dict, scenario_arg: Optional[str]) -> AnalysisSpec:
    """
    Derive the AnalysisSpec of a bag from its scenario's parameters.

    From ``--scenario`` (a shipped name or a .yaml file) if given; else from what the bag
    records: the whole scenario (custom_data ``nfodd_scenario``, both backends write it), else
    a shipped scenario's name with the recorded ``scenario_params`` over it (older bags), else
    ``scenario_params`` alone if it says its kind. Never from the name's spelling.
    """
    if scenario_arg:
        try:
            return _spec_from_scenario(load_scenario(scenario_arg))
        except ConfigError as e:
            raise AnalyseError(str(e)) from None
    if custom.get(KEY_SCENARIO_FULL):
        try:
            scn = Scenario.from_json(custom[KEY_SCENARIO_FULL])
        except (ValueError, KeyError, TypeError):
            raise AnalyseError(f"custom_data '{KEY_SCENARIO_FULL}' is not a scenario") from None
        return _spec_from_scenario(scn)
    name = next((str(custom[k]) for k in _SCENARIO_KEYS if custom.get(k)), None)
    params = _bag_params(custom)
    if name in SCENARIOS:
        spec = _spec_from_scenario(load_scenario(name))
        if params:
            fields = {f.name for f in dataclasses.fields(AnalysisSpec)} - {"name", "kind"}
            try:
                spec = spec.replace(**{k: v for k, v in params.items() if k in fields})
            except (MetricsError, TypeError) as e:
                raise AnalyseError(f"custom_data scenario_params: {e}") from None
        return spec
    if params and "kind" in params:
        try:
            return AnalysisSpec.from_dict(dict(params, name=name or params.get("name", "")))
        except (MetricsError, TypeError) as e:
            raise AnalyseError(f"custom_data scenario_params: {e}") from None
    if name:
        raise AnalyseError(f"the bag's scenario '{name}' is not a shipped one and the bag does "
                           f"not record its parameters: pass --scenario FILE.yaml")
    raise AnalyseError("the bag records no scenario (custom_data 'scenario'): pass --scenario "
                       "NAME or --scenario FILE.yaml")


#: log times beyond this are no simulated time of a run (the bag was recorded on wall clock)
_MAX_SIM_TIME_NS = 10 ** 6 * 10 ** 9  # 10^6 s


def place_samples(data) -> Tuple[Dict[str, np.ndarray], Dict[str, int], List[str]]:
    """
    Place each per-sample topic's messages at their samples, from their log times.

    Returns (signals, first_samples, notes): ``signals[topic][i]`` is sample
    ``first_samples[topic] + i``. Log times on the 100 us grid, one sample each (both nfodd
    backends, the nfodd recorder joining late included) give the sample exactly, a hole inside a
    topic is NaN. Receive times (``ros2 bag record --use-sim-time``: rosbag2 logs each message
    at the recorder's ROS time when it came, the latest /clock, so many messages share a log
    time; or log times off the grid) are taken as consecutive samples from an estimated first
    sample (the median of log time / 100 us minus the message's index, leaving out messages
    logged at 0, before a recorder had a /clock: right to within the /clock period and the
    graph's lag), with a note. Raises :class:`AnalyseError` for
    wall-clock log times (no sample can be known from them).
    """
    P = C.SAMPLE_PERIOD_NS
    signals: Dict[str, np.ndarray] = {}
    first: Dict[str, int] = {}
    notes: List[str] = []
    for topic in T.PER_SAMPLE_TOPICS:
        v = data.float64.get(topic)
        if v is None or not len(v):
            continue
        run = data.log_time_ns.run(topic) if hasattr(data.log_time_ns, "run") else None
        if run is not None and run[1] == len(v) and run[0] % P == 0 and \
                run[0] + (run[1] - 1) * P <= _MAX_SIM_TIME_NS:
            # one message a sample on consecutive samples (the reader's compact log times)
            signals[topic] = np.asarray(v, dtype=float)
            first[topic] = run[0] // P
            continue
        lt = np.asarray(data.log_time_ns.get(topic, np.arange(len(v)) * P), dtype=np.int64)
        if lt.size != len(v):
            lt = np.arange(len(v), dtype=np.int64) * P
        if int(lt[-1]) > _MAX_SIM_TIME_NS:
            raise AnalyseError(f"{topic}: log times are wall-clock time, not the run's "
                               "simulated time, so no sample can be placed (record with "
                               "'ros2 bag record --use-sim-time', or the nfodd recorder)")
        d = np.diff(lt)
        if np.all(lt % P == 0) and not np.any(d <= 0):
            k = lt // P
            k0 = int(k[0])
            if d.size and np.any(d > P):
                x = np.full(int(k[-1]) - k0 + 1, np.nan)
                x[k - k0] = v
                notes.append(f"{topic}: {x.size - len(v)} sample(s) missing inside the "
                             f"recording (samples {k0}-{int(k[-1])}): NaN there")
                v = x
        else:
            timed = lt > 0  # 0: logged before the recorder had a /clock
            i = np.arange(lt.size)
            est = (lt[timed] / P - i[timed]) if np.any(timed) else lt / P - i
            k0 = max(0, int(np.rint(np.median(est))))
            shared = lt.size - np.unique(lt).size
            why = (f"{shared} message(s) share a log time" if shared else
                   "not on the 100 us sample grid")
            notes.append(f"{topic}: log times are receive times ({why}): samples taken as "
                         f"consecutive from sample {k0} (t = {k0 * C.SAMPLE_PERIOD_S:g} s), "
                         "estimated from the log times (to within the /clock period; a "
                         "message the recorder lost shifts the rest)")
        signals[topic] = np.asarray(v, dtype=float)
        first[topic] = k0
    return signals, first, notes


def events_in_bag(data, topic: str) -> Optional[List[dict]]:
    """Decode an event topic (setpoint, control_enabled, guard actions); None: not recorded."""
    if topic not in data.topics:
        return None
    out, bad = [], 0
    for _, payload in data.other.get(topic, []):
        try:
            out.append(msgtypes.decode_message(T.EVENT_TOPICS[topic], payload))
        except Exception:  # noqa: BLE001 - a damaged message is skipped with a warning
            bad += 1
    if bad:
        data.warnings.append(f"{topic}: {bad} undecodable message(s) skipped")
    return sorted(out, key=lambda m: int(m["sample_index"]))


def setpoint_pairs(setpoints: Optional[List[dict]]) -> Optional[List[Tuple[int, float]]]:
    """(sample, nm) of decoded Setpoint messages, for compute_metrics; None stays None."""
    if setpoints is None:
        return None
    return [(int(m["sample_index"]), float(m["setpoint_nm"])) for m in setpoints]


def add_event_metrics(metrics: dict, spec: AnalysisSpec, setpoints: Optional[List[dict]],
                      enabled: Optional[List[dict]]) -> None:
    """
    Add the accepted setpoints and control_enabled changes (decoded messages) to the metrics.

    A flying-height run without the setpoint topic says, in ``_missing``, that its steps
    cannot be found.
    """
    def t(m) -> float:
        return round(int(m["sample_index"]) * C.SAMPLE_PERIOD_S, 10)

    if setpoints is None and spec.kind == "flying_height":
        metrics["_missing"].append(f"setpoint_steps, setpoint_changes: {T.ACCEPTED_SETPOINT} "
                                   "is not in the bag (recorded before it existed, or not "
                                   "recorded)")
    if setpoints is not None:
        metrics["accepted_setpoints"] = [
            {"t_s": t(m), "setpoint_nm": float(m["setpoint_nm"]), "source": str(m["source"])}
            for m in setpoints]
    if enabled is not None:
        metrics["control_enabled_changes"] = [
            {"t_s": t(m), "enabled": bool(m["enabled"]), "source": str(m["source"])}
            for m in enabled]


#: the guard topics and the name of their loop in ``aic_guard_actions``
GUARD_LOOPS = ((T.AIC_CONTROLLER_GUARD, "controller"), (T.AIC_MODEL_GUARD, "model"))


def guard_messages(records) -> List[dict]:
    """Decoded-message form of an in-process run's guard records (sample, action, state, why)."""
    return [{"sample_index": int(k), "action": a, "state": st, "reason": why}
            for k, a, st, why in records]


def add_guard_metrics(metrics: dict, guards: Mapping[str, Optional[List[dict]]]) -> None:
    """
    Add the divergence guards' actions (decoded GuardEvent messages per topic) to the metrics.

    ``aic_guard_actions``: every action but the initial record, in sample order, with its loop
    (controller, model); ``aic_final_state``: the controller guard's state at the end (ok,
    frozen, off: the AIC switched itself off, a degraded run). A bag without the controller's
    guard topic (recorded before it existed) says so in ``_missing``.
    """
    acts = []
    for topic, loop in GUARD_LOOPS:
        for m in guards.get(topic) or []:
            if m["action"] != "initial":
                acts.append({"t_s": round(int(m["sample_index"]) * C.SAMPLE_PERIOD_S, 10),
                             "loop": loop, "action": str(m["action"]),
                             "state": str(m["state"]), "reason": str(m["reason"])})
    ctrl = guards.get(T.AIC_CONTROLLER_GUARD)
    if ctrl is None:
        metrics.setdefault("_missing", []).append(
            f"aic_guard_actions, aic_final_state: {T.AIC_CONTROLLER_GUARD} is not in the bag "
            "(recorded before it existed, or not recorded)")
        return
    metrics["aic_guard_actions"] = sorted(acts, key=lambda a: a["t_s"])
    metrics["aic_final_state"] = str(ctrl[-1]["state"]) if ctrl else "ok"


def guards_in_bag(data) -> dict:
    """Decode the two guard topics of a bag: topic -> messages (None: not recorded)."""
    return {topic: events_in_bag(data, topic) for topic, _ in GUARD_LOOPS}


def json_doc(scenario: str, metrics: dict, notes: Sequence[str] = (), outcome=None) -> dict:
    """Return the --json document: metrics, each metric not computed with why, the notes."""
    from .report import not_computed
    doc = {"scenario": scenario, "metrics": json_safe(metrics),
           "not_computed": not_computed(metrics), "notes": list(notes)}
    if outcome is not None:
        doc["verdict"] = outcome.to_json()
    return doc


def write_json(path: str, scenario: str, outcome) -> None:
    """Write the --json document of a run's outcome; OSError for the caller to word."""
    doc = json_doc(scenario, outcome.metrics, outcome.notes, outcome)
    Path(path).write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")


def record_from_bag(data, spec: AnalysisSpec, where: str = "") -> RunRecord:
    """
    Return the record of a bag (:class:`~nfodd_bringup.verdict.RunRecord`).

    Its per-sample topics placed at their samples, its setpoints, control_enabled changes and
    guard actions.

    Raises :class:`AnalyseError` for a bag with no per-sample topic at all.
    """
    signals, first, notes = place_samples(data)
    if not signals:
        need = ", ".join(REQUIRED_TOPICS[spec.kind])
        what = "has no messages on any per-sample topic" if data.topics else "has no topics"
        raise AnalyseError(f"{where}bag {what} (scenario '{spec.name}' needs {need}; "
                           f"recorded by another program?)")
    late = {t: k for t, k in first.items() if k > 0}
    if late:
        k0 = min(late.values())
        notes.append(f"the recording starts late: first sample {k0} (t = "
                     f"{k0 * C.SAMPLE_PERIOD_S:g} s) on {len(late)} of {len(first)} topic(s)")
    return RunRecord(signals=signals, first_samples=first,
                     setpoints=events_in_bag(data, T.ACCEPTED_SETPOINT),
                     enabled=events_in_bag(data, T.CONTROL_ENABLED),
                     guards=guards_in_bag(data), notes=notes)


def verdict_row(outcome) -> Tuple[str, str, str]:
    """Return the table's row of the verdict (label, paper, this run)."""
    text = outcome.status
    if outcome.reasons:
        text += ": " + "; ".join(outcome.reasons)
    return ("run verdict (nfodd run exit status)", "-", f"{text} (exit {outcome.exit_code})")


def present(spec: AnalysisSpec, rec: RunRecord, outcome, *, bag_path: str, duration_s: float,
            truncated: bool = False, data_for_report=None, json_path: Optional[str] = None,
            report_dir: Optional[str] = None, quiet: bool = False, custom: Mapping = (),
            out=None, err=None) -> Optional[Path]:
    """
    Print a run's table, write its JSON and (with ``report_dir``) its HTML report.

    ``data_for_report``: a callable returning the bag's data (read only for the report).
    Returns the report's index.html, or None. Raises :class:`AnalyseError` (one line).
    """
    from . import report
    out = sys.stdout if out is None else out
    err = sys.stderr if err is None else err
    metrics = outcome.metrics
    extra = {}
    rtf = dict(custom).get(bagmod.KEY_REAL_TIME_FACTOR)
    if rtf:
        extra["real_time_factor"] = ("real-time factor (simulated / wall-clock)", "-", rtf)
    extra["verdict"] = verdict_row(outcome)
    rows = report.metrics_rows(spec, metrics, extra)
    if not quiet:
        print(f"scenario: {spec.name}   bag: {bag_path}   simulated "
              f"{duration_s:.3f} s{'   (TRUNCATED)' if truncated else ''}", file=out)
        print(report.format_table(rows), file=out)
    if json_path:
        try:
            write_json(json_path, spec.name, outcome)
        except OSError as e:
            raise AnalyseError(f"cannot write {json_path}: {e.strerror or e}") from None
    if not report_dir:
        return None
    from .figures import make_figures
    data = data_for_report()
    out_dir = Path(report_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise AnalyseError(f"cannot create {out_dir}: {e.strerror or e}") from None
    bar = Progress("figures", err, plain=False, keep=False)
    try:
        figs, fig_notes = make_figures(data, spec, metrics, out_dir, progress=bar.step,
                                       signals=rec.signals, first_samples=rec.first_samples)
    finally:
        bar.close()
    fig_notes = list(metrics.get("_missing", [])) + fig_notes
    bag_info = {"path": bag_path, "files": ", ".join(data.files),
                "size (bytes)": data.file_size, "chunks": data.chunks,
                "simulated duration (s)": f"{data.duration_s:.4f}",
                "truncated": data.truncated, "MCAP profile": data.profile,
                "written by": data.library}
    topics = [(t, typ, data.message_counts.get(t, 0)) for t, typ in sorted(data.topics.items())]
    index = report.write_html(out_dir, title=f"nfodd run: {spec.name}", rows=rows,
                              figures=figs, spec=spec, bag_info=bag_info, topics=topics,
                              warnings=data.warnings + outcome.notes, notes=fig_notes,
                              custom_data=data.custom_data)
    if not quiet:
        print(f"report: {index} ({len(figs)} figures)", file=out)
    return index


def kind_before_reading(bag, scenario_arg: Optional[str] = None) -> Optional[str]:
    """Return the kind of a bag's run from its metadata.yaml alone (None: it does not say)."""
    try:
        _, meta, _ = bagmod.metadata.resolve_bag(bag)
        return spec_for_bag(bagmod.metadata.custom_data_of(meta), scenario_arg).kind
    except Exception:  # noqa: BLE001 - read_bag then reads every topic and says what is wrong
        return None


def read_for_analysis(bag, progress=None, scenario_arg: Optional[str] = None):
    """read_bag of what the analysis uses (every topic when the kind is not known yet)."""
    kind = kind_before_reading(bag, scenario_arg)
    return read_bag(bag, progress=progress, exclude=topics_not_read(kind) if kind else None)


def analyse(args: argparse.Namespace, out=None, err=None, data=None) -> int:
    """
    Run the analysis for parsed arguments; raises BagError/AnalyseError for user errors.

    ``data``: the bag as already read (:func:`read_for_analysis`), else it is read here.
    """
    out = sys.stdout if out is None else out
    err = sys.stderr if err is None else err
    if data is None:
        bar = Progress("reading bag", err, plain=False, keep=False)
        try:
            data = read_for_analysis(args.bag, bar.fraction, args.scenario)
        finally:
            bar.close()
    for wmsg in data.warnings:
        print(f"warning: {wmsg}", file=err)
    spec = spec_for_bag(data.custom_data, args.scenario)
    try:
        spec = spec.replace(
            window_before_s=args.before, window_after_s=args.after,
            tracking_window_s=args.tracking_window, hysteresis_window_open_s=args.open_window,
            hysteresis_window_aic_s=args.aic_window, control_start_s=args.control_start,
            identification_end_s=args.identification_end, setpoint_nm=args.setpoint,
            tracking_zoom_s=args.zoom, takeoff_zoom_s=args.takeoff_zoom,
            free_zoom_s=args.free_zoom)
    except MetricsError as e:
        raise AnalyseError(str(e)) from None
    rec = record_from_bag(data, spec, f"{args.bag}: ")
    for note in rec.notes:
        print(f"warning: {note}", file=err)
    outcome = judge(spec, rec)
    for m in outcome.metrics.get("_missing", []):
        print(f"warning: not computed: {m}", file=err)
    present(spec, rec, outcome, bag_path=args.bag, duration_s=data.duration_s,
            truncated=data.truncated, data_for_report=lambda: data, json_path=args.json,
            report_dir=None if args.no_report else args.report, quiet=args.quiet,
            custom=data.custom_data, out=out, err=err)
    for kind, text in outcome.lines:
        print(f"verdict: {kind}: {text}", file=err)
    return 0


def main(argv: Optional[Sequence[str]] = None, prog: str = "nfodd analyse", data=None) -> int:
    """
    Entry point (console script ``analyse``; also ``nfodd analyse``). Returns the exit code.

    ``data``: the bag already read by the caller (``nfodd run``), not read again.
    """
    parser = build_parser(prog)
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # --help (0) or a usage error (2): argparse already printed
        return int(e.code) if isinstance(e.code, int) else 2
    try:
        return analyse(args, data=data)
    except (BagError, AnalyseError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130
    except Exception as e:  # noqa: BLE001 - never a traceback for the user
        if args.debug:
            raise
        msg = str(e).splitlines()[0] if str(e) else ""
        print(f"error: unexpected {type(e).__name__}: {msg} (rerun with --debug for details)",
              file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
