"""``nfodd analyse <bag>``: the paper's metrics (and optionally figures and an HTML report) of a
recorded run.

Exit codes: 0 success (warnings possible), 2 the bag cannot be analysed (missing, empty,
corrupt, not an MCAP bag, or lacking the scenario's topics) or bad arguments. Errors are one
line, ``error: ...``, on stderr; a truncated bag is analysed up to its last complete chunk
with a ``warning: ...`` line.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Optional, Sequence

from nfodd_common import topics as T

from . import bag as bagmod
from .bag import BagError, read_bag
from .metrics import (DEFAULT_AFTER_WINDOW_S, DEFAULT_BEFORE_WINDOW_S, DEFAULT_TRACKING_WINDOW_S,
                      SCENARIOS, MetricsError, compute_metrics, default_scenario, scenario_kind)

#: Topics without which a scenario's headline metrics cannot be computed.
REQUIRED_TOPICS = {
    "tracking": [T.AIC_SYSTEM_ERROR_NM, T.LDV_DISK_NM],
    "hysteresis": [T.LDV_SLIDER_NM, T.AIC_COMMAND_NM],
    "flying-height": [T.LDV_FLYING_HEIGHT_NM],
}

_SCENARIO_KEYS = (bagmod.KEY_SCENARIO, "scenario_name")
_PARAM_KEYS = (bagmod.KEY_SCENARIO_PARAMS, "scenario_parameters", "parameters")


class AnalyseError(Exception):
    """A one-line user error of the analysis."""


def build_parser(prog: str = "nfodd analyse") -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=prog,
        description="Compute the paper's figures of merit from a recorded nfodd bag (a rosbag2 "
                    "directory or its .mcap file), print them next to the paper's values, and "
                    "optionally write them as JSON and as an HTML report with figures.",
        epilog="Windows are in seconds of simulated time; defaults follow the paper (fig. 10: "
               "2.45-2.5 s; fig. 14/15: 5-5.1 s and 9-9.1 s; fig. 13: 0.25-0.35 s and 2-2.1 s). "
               "Exit status: 0 ok, 2 error.")
    p.add_argument("bag", help="bag directory (with metadata.yaml) or .mcap file")
    p.add_argument("--scenario", metavar="NAME",
                   help=f"scenario ({', '.join(SCENARIOS)}); default: the one recorded in the bag")
    p.add_argument("--json", metavar="FILE", help='write {"scenario": NAME, "metrics": {...}}')
    p.add_argument("--report", metavar="DIR", help="write PNG figures and index.html to DIR")
    w = p.add_argument_group("windows and timing (override the bag's scenario parameters)")
    w.add_argument("--before", nargs=2, type=float, metavar=("A", "B"),
                   help=f"flying height 'before' window (default {DEFAULT_BEFORE_WINDOW_S[0]:g} "
                        f"{DEFAULT_BEFORE_WINDOW_S[1]:g})")
    w.add_argument("--after", nargs=2, type=float, metavar=("A", "B"),
                   help=f"flying height 'after' window (default {DEFAULT_AFTER_WINDOW_S[0]:g} "
                        f"{DEFAULT_AFTER_WINDOW_S[1]:g})")
    w.add_argument("--tracking-window", nargs=2, type=float, metavar=("A", "B"),
                   help=f"tracking-error peak window (default {DEFAULT_TRACKING_WINDOW_S[0]:g} "
                        f"{DEFAULT_TRACKING_WINDOW_S[1]:g})")
    w.add_argument("--open-window", nargs=2, type=float, metavar=("A", "B"),
                   help="hysteresis open-loop window (default: the scenario's open-loop phase)")
    w.add_argument("--aic-window", nargs=2, type=float, metavar=("A", "B"),
                   help="hysteresis AIC window (default: last 1 s of control, outside the "
                        "open-loop phase)")
    w.add_argument("--zoom", nargs=2, type=float, metavar=("A", "B"),
                   help="tracking zoom figure (default: the tracking window)")
    w.add_argument("--takeoff-zoom", nargs=2, type=float, metavar=("A", "B"),
                   help="free-flying zoom (a) (default 0.25 0.35)")
    w.add_argument("--free-zoom", nargs=2, type=float, metavar=("A", "B"),
                   help="free-flying zoom (b) (default 2.0 2.1)")
    w.add_argument("--control-start", type=float, metavar="S", help="control start time (s)")
    w.add_argument("--identification-end", type=float, metavar="S",
                   help="end of identification (s)")
    w.add_argument("--setpoint", type=float, metavar="NM", help="flying-height setpoint (nm)")
    p.add_argument("--quiet", action="store_true", help="do not print the table")
    p.add_argument("--debug", action="store_true", help="show tracebacks of unexpected errors")
    return p


class _Progress:
    """Progress on stderr when it is a terminal (percent of file bytes, then figures)."""

    def __init__(self, enabled: bool):
        self.enabled = enabled
        self.last = None
        self.active = False

    def read(self, frac: float) -> None:
        if not self.enabled:
            return
        pct = int(frac * 100)
        if pct != self.last:
            self.last = pct
            sys.stderr.write(f"\rreading bag: {pct:3d}%")
            sys.stderr.flush()
            self.active = True

    def figure(self, i: int, n: int, label: str) -> None:
        if not self.enabled:
            return
        sys.stderr.write(f"\rfigures: {i}/{n} {label:<30}")
        sys.stderr.flush()
        self.active = True

    def done(self) -> None:
        if self.enabled and self.active:
            sys.stderr.write("\r" + " " * 60 + "\r")
            sys.stderr.flush()
            self.active = False


def _scenario_from_bag(custom: dict, name_override: Optional[str]) -> dict:
    name = name_override
    if not name:
        for k in _SCENARIO_KEYS:
            if custom.get(k):
                name = str(custom[k])
                break
    if not name:
        raise AnalyseError("the bag records no scenario name (custom_data 'scenario'): "
                           "pass --scenario NAME")
    try:
        scenario_kind(name)
    except MetricsError as e:
        raise AnalyseError(str(e)) from None
    sc = default_scenario(name)
    for k in _PARAM_KEYS:
        if custom.get(k):
            try:
                params = json.loads(custom[k])
            except ValueError:
                raise AnalyseError(f"custom_data '{k}' is not valid JSON") from None
            if isinstance(params, dict):
                sc.update({kk: vv for kk, vv in params.items() if vv is not None})
            break
    sc["name"] = name
    return sc


def _json_safe(obj):
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    if hasattr(obj, "item"):
        return _json_safe(obj.item())
    return obj


def analyse(args: argparse.Namespace, out=None, err=None) -> int:
    """Run the analysis for parsed arguments; raises BagError/AnalyseError for user errors."""
    out = sys.stdout if out is None else out
    err = sys.stderr if err is None else err
    progress = _Progress(enabled=err.isatty() if hasattr(err, "isatty") else False)
    try:
        data = read_bag(args.bag, progress=progress.read)
    finally:
        progress.done()
    for wmsg in data.warnings:
        print(f"warning: {wmsg}", file=err)
    sc = _scenario_from_bag(data.custom_data, args.scenario)
    overrides = {"window_before_s": args.before, "window_after_s": args.after,
                 "tracking_window_s": args.tracking_window,
                 "hysteresis_window_open_s": args.open_window,
                 "hysteresis_window_aic_s": args.aic_window,
                 "control_start_s": args.control_start,
                 "identification_end_s": args.identification_end, "setpoint_nm": args.setpoint}
    sc.update({k: (list(v) if isinstance(v, list) else v) for k, v in overrides.items()
               if v is not None})
    kind = scenario_kind(sc["name"])
    have = {t for t, v in data.float64.items() if len(v)}
    missing = [t for t in REQUIRED_TOPICS[kind] if t not in have]
    if missing:
        what = "has no messages on" if data.topics else "has no topics, needs"
        raise AnalyseError(f"{args.bag}: bag {what} {', '.join(missing)} "
                           f"(needed for scenario '{sc['name']}'; recorded by another program?)")
    try:
        metrics = compute_metrics(sc, data.float64)
    except MetricsError as e:
        raise AnalyseError(str(e)) from None
    for m in metrics.get("_missing", []):
        print(f"warning: not computed: {m}", file=err)

    from . import report
    extra = {}
    rtf = data.custom_data.get(bagmod.KEY_REAL_TIME_FACTOR)
    if rtf:
        extra["real_time_factor"] = ("real-time factor (simulated / wall-clock)", "-", rtf)
    rows = report.metrics_rows(sc["name"], metrics, extra)
    if not args.quiet:
        print(f"scenario: {sc['name']}   bag: {args.bag}   simulated "
              f"{data.duration_s:.3f} s{'   (TRUNCATED)' if data.truncated else ''}", file=out)
        print(report.format_table(rows), file=out)

    if args.json:
        payload = {"scenario": sc["name"], "metrics": _json_safe(metrics)}
        try:
            Path(args.json).write_text(json.dumps(payload, indent=2) + "\n", encoding="utf-8")
        except OSError as e:
            raise AnalyseError(f"cannot write {args.json}: {e.strerror or e}") from None

    if args.report:
        out_dir = Path(args.report)
        try:
            out_dir.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise AnalyseError(f"cannot create {out_dir}: {e.strerror or e}") from None
        zooms = {}
        if args.zoom:
            zooms["tracking"] = tuple(args.zoom)
        elif sc.get("tracking_window_s"):
            zooms["tracking"] = tuple(sc["tracking_window_s"])
        if args.takeoff_zoom:
            zooms["takeoff"] = tuple(args.takeoff_zoom)
        if args.free_zoom:
            zooms["free"] = tuple(args.free_zoom)
        try:
            figs, notes = report.make_figures(data, sc, metrics, out_dir, zooms=zooms,
                                              progress=progress.figure)
        finally:
            progress.done()
        notes = list(metrics.get("_missing", [])) + notes
        bag_info = {"path": args.bag, "files": ", ".join(data.files),
                    "size (bytes)": data.file_size, "chunks": data.chunks,
                    "simulated duration (s)": f"{data.duration_s:.4f}",
                    "truncated": data.truncated, "MCAP profile": data.profile,
                    "written by": data.library}
        topics = [(t, typ, data.message_counts.get(t, 0)) for t, typ in sorted(data.topics.items())]
        index = report.write_html(out_dir, title=f"nfodd run: {sc['name']}", rows=rows,
                                  figures=figs, scenario=sc, bag_info=bag_info, topics=topics,
                                  warnings=data.warnings, notes=notes,
                                  custom_data=data.custom_data)
        if not args.quiet:
            print(f"report: {index} ({len(figs)} figures)", file=out)
    return 0


def main(argv: Optional[Sequence[str]] = None, prog: str = "nfodd analyse") -> int:
    """Entry point (console script ``analyse``; also ``nfodd analyse``). Returns the exit code."""
    parser = build_parser(prog)
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # --help (0) or a usage error (2): argparse already printed
        return int(e.code) if isinstance(e.code, int) else 2
    try:
        return analyse(args)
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
