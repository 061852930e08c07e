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
``nfodd``: run the paper's experiments (in-process or as a ROS 2 node graph) and analyse bags.

    nfodd run <scenario> [--backend inprocess|graph] [--seed N] [--duration S]
                         [--json FILE] [--out DIR] [--no-report] [--composed]
    nfodd analyse <bag> [--json FILE] [--report DIR | --no-report] ...
    nfodd sweep <scenario> --seeds 1-50 [--set key=v1,v2 ...] --out DIR   (see sweep/)
    nfodd scenarios
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Sequence, Tuple

from nfodd_common import constants as C
from nfodd_common import topics as T
from nfodd_common.params import ConfigError

from .analysis_spec import MetricsError, analysis_spec
from .progress import Progress
from .scenarios import SCENARIOS, load_scenario
from .verdict import EXIT_DEGRADED, EXIT_FAULT
from .verdict import EXIT_STATUS as RUN_EXIT_STATUS

#: the run's exit codes, by the names callers of the CLI module use
DEGRADED_EXIT_CODE, FAULT_EXIT_CODE = EXIT_DEGRADED, EXIT_FAULT


class CliError(Exception):
    """A user error, printed as one line."""


def _default_out(scenario: str, backend: str) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return Path("runs") / f"{scenario}-{backend}-{stamp}"


def _why(exc: OSError) -> str:
    return exc.strerror or str(exc)


def check_output_dir(path: Path, option: str) -> None:
    """Create ``path`` (and its parents) and check that a file can be written in it."""
    if path.exists() and not path.is_dir():
        raise CliError(f"{option} {path}: is a file, not a directory")
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError as exc:
        raise CliError(f"{option} {path}: cannot write there: {_why(exc)}") from None


def check_output_file(path: Path, option: str) -> None:
    """Check that ``path`` can be written (its directory exists and is writable) without it."""
    if path.is_dir():
        raise CliError(f"{option} {path}: is a directory")
    parent = path.parent
    if not parent.is_dir():
        raise CliError(f"{option} {path}: directory {parent} does not exist")
    try:
        if path.exists():
            with open(path, "r+b"):
                pass
        else:
            with tempfile.NamedTemporaryFile(dir=parent, prefix=f".{path.name}."):
                pass
    except OSError as exc:
        raise CliError(f"{option} {path}: cannot write it: {_why(exc)}") from None


class _StopSignals:
    """
    SIGINT, SIGTERM and SIGHUP of an in-process run, as the graph launcher handles them.

    While ``raising``, the first signal raises :class:`graph.RunStopped` (the run loop keeps
    what it has); afterwards (the bag being written) a signal is only noted in ``pending``, so
    the bag is closed before the exit.
    """

    SIGNALS = ("SIGINT", "SIGTERM", "SIGHUP")

    def __init__(self):
        self.raising = True
        self.pending: Optional[int] = None
        self._old: dict = {}

    def __enter__(self):
        import signal
        import threading
        if threading.current_thread() is threading.main_thread():
            for name in self.SIGNALS:
                sig = getattr(signal, name)
                self._old[sig] = signal.signal(sig, self._on_signal)
        return self

    def _on_signal(self, signum, frame):  # noqa: ARG002
        from .graph import RunStopped
        if self.raising:
            self.raising = False
            raise RunStopped(signum)
        if self.pending is None:
            self.pending = signum

    def held(self) -> "_Held":
        """Return a block a signal does not cut (a write to the bag): raised at its end."""
        return _Held(self)

    def __exit__(self, *exc):
        import signal
        for sig, old in self._old.items():
            signal.signal(sig, old)
        return False


class _Held:
    """:meth:`_StopSignals.held`: a signal inside the block is raised when it ends."""

    def __init__(self, stop: _StopSignals):
        self._stop = stop
        self._was = False

    def __enter__(self):
        self._was, self._stop.raising = self._stop.raising, False

    def __exit__(self, *exc):
        stop = self._stop
        if not self._was:
            return False
        if stop.pending is not None and exc[0] is None:
            from .graph import RunStopped
            signum, stop.pending = stop.pending, None
            raise RunStopped(signum)
        stop.raising = True
        return False


def _signal_name(signum: int) -> str:
    import signal
    return signal.Signals(signum).name


def _write_json(path: Optional[str], scenario: str, outcome, bag_dir: Path) -> None:
    """Write the document `nfodd analyse --json` writes (metrics, not computed, notes, verdict)."""
    from .analyse import write_json
    if not path:
        return
    try:
        write_json(path, scenario, outcome)
    except OSError as exc:  # checked before the run; the disk may have filled since
        raise CliError(f"--json {path}: cannot write it: {_why(exc)} "
                       f"(the bag {bag_dir} is kept)") from None


@dataclass
class _Finished:
    """What a run left for the verdict: its record and how it ended."""

    record: object  # verdict.RunRecord
    wall_s: float
    n_samples: int
    #: the signal that stopped the run (during it, or while its bag was written), else None
    signum: Optional[int] = None
    during_run: bool = True
    #: the bag as read for the record (the report's figures use it too), if it was read
    data: object = None


def _load_run(args):
    """Load the scenario and its analysis, every node parameter checked before anything runs."""
    from .inprocess import build_stages
    from nfodd_common.params import run_samples
    try:
        scn = load_scenario(args.scenario, seed=args.seed, duration_s=args.duration)
        _apply_sets(scn, getattr(args, "sets", ()))
        run_samples(scn.duration_s)  # at least one sample
        spec = analysis_spec(scn)  # the controller's mode is one the analysis knows
        build_stages(scn)
    except (ConfigError, MetricsError) as e:
        text = str(e)  # a scenario file's errors name the file already
        if args.duration is not None and "duration_s" in text and "shorter" in text:
            text = f"--duration {args.duration:g}: {text}"
        raise CliError(text if text.startswith(args.scenario) else f"{args.scenario}: {text}") \
            from None
    return scn, spec


def _apply_sets(scn, sets: Sequence[str]) -> None:
    """Apply ``--set NODE.PARAM=V`` options to the scenario (checked by the caller's build)."""
    from .scenarios import check_node_params
    from .sweep.plan import SweepError, parse_set
    seen = set()
    for text in sets:
        try:
            key, values = parse_set(text)
        except SweepError as e:
            raise CliError(str(e)) from None
        if len(values) != 1:
            raise CliError(f"--set {text}: one value per parameter for a run (nfodd sweep "
                           "sweeps several)")
        if key in seen:
            raise CliError(f"--set {key} is given twice")
        seen.add(key)
        node, name = key.split(".", 1)
        values = check_node_params(node, {name: values[0]}, "--set: ")
        scn.params.setdefault(node, {}).update(values)


def _check_outputs(args, scn) -> Tuple[Path, Path]:
    """Return the output directory and bag path, checked before the run (no run lost to them)."""
    out = Path(args.out) if args.out else _default_out(scn.name, args.backend)
    bag_dir = out / "bag"
    if bag_dir.is_dir() and any(bag_dir.iterdir()):
        raise CliError(f"{bag_dir} already holds a bag; choose another --out")
    if bag_dir.exists() and not bag_dir.is_dir():
        raise CliError(f"{bag_dir} is a file; choose another --out")
    check_output_dir(out, "--out")
    if args.json:
        check_output_file(Path(args.json), "--json")
    from .bag.writer import check_room
    try:
        check_room(out, scn.duration_s, option="--out")
    except OSError as e:
        raise CliError(e.strerror or str(e)) from None
    return out, bag_dir


def _run_inprocess(args, scn, spec, bag_dir: Path) -> _Finished:
    """
    Run the cores in this process, streaming the samples to the bag.

    A signal stops the run, not the bag. The run keeps the per-sample topics its analysis
    reads (one array each), so a bag that failed (a full disk) still leaves the whole run's
    metrics.
    """
    import numpy as np
    from .analyse import ANALYSIS_TOPICS
    from .bag import BagError
    from .inprocess import COLUMNS, run_inprocess
    from .recording import StreamedBag
    from .verdict import judge, record_from_result
    stop = _StopSignals()
    bar = Progress("in-process")
    used = [i for i, t in enumerate(COLUMNS) if t in ANALYSIS_TOPICS[spec.kind]]
    kept = np.empty((len(used), C.samples(scn.duration_s)))
    failed = []  # the bag's write error; the run goes on without its bag

    try:
        bag = StreamedBag(scn, bag_dir, COLUMNS)
    except BagError as e:  # no room to start it
        raise CliError(str(e)) from None
    with stop:
        with bag:
            def to_bag(write, *a):
                if not failed:
                    try:
                        with stop.held():  # a window is written whole, then the signal
                            write(*a)
                    except BagError as e:  # e.g. disk full: closed at its last whole chunk
                        failed.append(e)

            def sink(k0, rows):
                kept[:, k0:k0 + len(rows)] = rows[:, used].T
                to_bag(bag.rows, k0, rows)

            def weights_sink(ks, model_w, controller_w):
                to_bag(bag.weights, ks, model_w, controller_w)

            try:
                result = run_inprocess(scn, progress=bar, keep_on_interrupt=True, sink=sink,
                                       weights_sink=weights_sink)
            finally:
                stop.raising = False  # from here on a signal waits for the bag's close
                bar.close()
            to_bag(bag.finish, result)
        rec = record_from_result(result)
        rec.signals = {COLUMNS[i]: kept[j, :result.n_samples] for j, i in enumerate(used)}
        rec.signals_owned = True  # nobody else reads them: the metrics mask them in place
        if failed:
            kept_json = "no --json: the metrics are not kept"
            if args.json:  # the run's metrics are in memory: keep them
                _write_json(args.json, scn.name, judge(spec, rec), bag_dir)
                kept_json = f"the run's metrics are in {args.json}"
            raise CliError(f"{failed[0]}; {kept_json}") from None
    run = _Finished(rec, result.wall_s, result.n_samples)
    if result.interrupted is not None:
        run.signum = getattr(result.interrupted, "signum", None) or 2  # plain ^C: SIGINT
    elif stop.pending is not None:
        run.signum, run.during_run = stop.pending, False
    return run


def _run_graph(args, scn, spec, out: Path, bag_dir: Path) -> _Finished:
    """Run the node graph, then read its bag (a node that died: what its bag holds, exit 2)."""
    from .analyse import AnalyseError, record_from_bag, topics_not_read
    from .bag import read_bag
    from .graph import GraphError, run_graph
    bar = Progress("graph")
    try:
        g = run_graph(scn, out, composed=args.composed, progress=bar)
    except GraphError as e:
        err = e
    else:
        err = None
    finally:
        bar.close()
    if err is not None:
        _partial_graph_run(args, scn, spec, out, bag_dir, err)
    data = read_bag(g.bag_dir, exclude=topics_not_read(spec.kind))
    for w in data.warnings:
        print(f"warning: {w}", file=sys.stderr)
    try:
        rec = record_from_bag(data, spec, f"{g.bag_dir}: ")
    except AnalyseError as e:
        raise CliError(str(e)) from None
    n = (len(rec.signals[T.PZT_DRIVE]) if T.PZT_DRIVE in rec.signals  # (not read: counted)
         else int(data.message_counts.get(T.PZT_DRIVE, 0)))
    return _Finished(rec, g.wall_s, n, data=data)


def _partial_graph_run(args, scn, spec, out: Path, bag_dir: Path, err) -> None:
    """Judge what the bag of a failed graph run (a node died) holds, then raise its error."""
    from .analyse import AnalyseError, present, record_from_bag
    from .bag import BagError, read_bag
    from .verdict import judge
    if not bag_dir.is_dir() or not any(bag_dir.iterdir()):
        raise CliError(str(err))  # refused before anything was recorded: no bag to speak of
    try:
        data = read_bag(bag_dir)
    except BagError as e:
        print(f"nfodd: no metrics: {e}", file=sys.stderr)
    else:
        for w in data.warnings:
            print(f"warning: {w}", file=sys.stderr)
        try:
            rec = record_from_bag(data, spec)
            outcome = judge(spec, rec)
        except Exception as e:  # noqa: BLE001  a partial bag: say why, keep the error line
            print(f"nfodd: no metrics from the partial bag: {' '.join(str(e).split())}",
                  file=sys.stderr)
        else:
            _write_json(args.json, scn.name, outcome, bag_dir)
            try:
                present(spec, rec, outcome, bag_path=str(bag_dir), duration_s=data.duration_s,
                        truncated=data.truncated, data_for_report=lambda: data,
                        report_dir=None if args.no_report else str(out / "report"),
                        custom=data.custom_data)
            except AnalyseError as e:
                print(f"nfodd: {e}", file=sys.stderr)
    raise CliError(f"{err} (partial bag kept at {bag_dir})")


def _stopped(args, scn, spec, run: _Finished, bag_dir: Path) -> int:
    """Report a run stopped by a signal: its metrics as far as it got, one line, 128 + signal."""
    from .verdict import judge
    _write_json(args.json, scn.name, judge(spec, run.record), bag_dir)
    name = _signal_name(run.signum)
    if run.during_run:
        n = run.n_samples
        print(f"nfodd: {name}: run stopped at sample {n}/{C.samples(scn.duration_s)}, bag "
              f"closed with {n} samples: {bag_dir}", file=sys.stderr)
    else:
        print(f"nfodd: {name}: stopped after the run, bag closed: {bag_dir}", file=sys.stderr)
    return 128 + run.signum


def _write_outputs(args, scn, spec, run: _Finished, outcome, out: Path, bag_dir: Path) -> None:
    """Write the run's table, JSON and report (the bag's analysis, as `nfodd analyse` gives it)."""
    from .analyse import AnalyseError, present, record_from_bag, topics_not_read
    from .bag import read_bag
    _write_json(args.json, scn.name, outcome, bag_dir)
    rec = run.record
    try:
        if rec.signals_owned and not args.no_report:
            # the metrics masked the record's samples: the figures take them from the bag
            run.record.signals = {}
            run.data = read_bag(bag_dir, exclude=topics_not_read(spec.kind))
            rec = record_from_bag(run.data, spec, f"{bag_dir}: ")
        index = present(spec, rec, outcome, bag_path=str(bag_dir),
                        duration_s=run.n_samples * C.SAMPLE_PERIOD_S,
                        data_for_report=lambda: run.data if run.data is not None else
                        read_bag(bag_dir, exclude=topics_not_read(spec.kind)),
                        report_dir=None if args.no_report else str(out / "report"))
    except AnalyseError as e:
        raise CliError(f"{e} (the bag {bag_dir} is kept)") from None
    if index is not None:
        print(f"nfodd: open {Path(index).resolve()}", file=sys.stderr)


def _verdict_lines(outcome, bag_dir: Path) -> int:
    """One line per cause of a fault or degraded run (and each note); the exit code."""
    for kind, text in outcome.lines:
        tail = f"; bag kept at {bag_dir}" if kind != "note" else ""
        print(f"nfodd: {kind}: {text}{tail}", file=sys.stderr)
    return outcome.exit_code


def cmd_run(args: argparse.Namespace) -> int:
    from .verdict import judge
    scn, spec = _load_run(args)
    out, bag_dir = _check_outputs(args, scn)
    print(f"nfodd: scenario {scn.name}, seed {scn.seed}, {scn.duration_s:g} s simulated, "
          f"backend {args.backend}{' (composed)' if args.composed else ''}, output {out}",
          file=sys.stderr)
    if args.backend == "inprocess":
        run = _run_inprocess(args, scn, spec, bag_dir)
    else:
        run = _run_graph(args, scn, spec, out, bag_dir)
    if run.signum is not None:
        return _stopped(args, scn, spec, run, bag_dir)
    outcome = judge(spec, run.record)
    sim_s = run.n_samples * C.SAMPLE_PERIOD_S
    rtf = sim_s / run.wall_s if run.wall_s > 0 else float("nan")
    print(f"nfodd: {sim_s:g} s simulated in {run.wall_s:.1f} s wall clock (real-time factor "
          f"{rtf:.2f}); bag: {bag_dir}", file=sys.stderr)
    _write_outputs(args, scn, spec, run, outcome, out, bag_dir)
    return _verdict_lines(outcome, bag_dir)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="nfodd",
        description="Adaptive inverse control of a near-field optical disk drive pickup head "
                    "(ROS 2 Jazzy): run the paper's experiments and analyse recorded bags.",
        epilog="Commands of the ./nfodd script beside these: setup (build the workspace into "
               "./install and compile the kernels), test [PYTEST ARGS] (the test suite), shell (a "
               "shell with the environment). Scenarios: " + ", ".join(SCENARIOS) + " and the "
               "fault files (nfodd scenarios). Example: nfodd run flying-height-1650 "
               "--backend graph --out runs/fh1650")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    r = sub.add_parser("run", help="run a paper experiment and report on it",
                       description="Run a scenario end to end: simulate, record a bag (OUT/bag), "
                                   "print the paper's numbers beside this run's and write an HTML "
                                   "report (OUT/report/index.html).",
                       epilog=RUN_EXIT_STATUS)
    r.add_argument("scenario", help=f"one of {', '.join(SCENARIOS)}, or a parameter .yaml file")
    r.add_argument("--backend", choices=("inprocess", "graph"), default="inprocess",
                   help="inprocess: the cores in this process; graph: each ROS 2 node its own "
                        "process over DDS (default: inprocess)")
    r.add_argument("--seed", type=int, help="random seed (default: the scenario file's)")
    r.add_argument("--duration", type=float, metavar="S",
                   help="simulated seconds (default: the scenario's)")
    r.add_argument("--json", metavar="FILE",
                   help='write {"scenario": ..., "metrics": {...}} to FILE')
    r.add_argument("--out", metavar="DIR",
                   help="output directory (default: runs/<scenario>-<backend>-<time>)")
    r.add_argument("--no-report", action="store_true",
                   help="print the table only, no figures/HTML")
    r.add_argument("--composed", action="store_true",
                   help="graph backend: all nodes in one process (one executor)")
    r.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                   help="set a node parameter over the scenario's (repeatable): NODE.PARAM=V "
                        "or PARAM=V for a name one node declares, V read as ROS 2 reads "
                        "'-p PARAM:=V' (as in nfodd sweep --set, one value)")
    r.set_defaults(func=cmd_run)
    a = sub.add_parser("analyse", help="analyse a recorded bag (see: nfodd analyse --help)",
                       add_help=False)
    a.add_argument("rest", nargs=argparse.REMAINDER)
    a.set_defaults(func=None)
    s = sub.add_parser("scenarios", help="list the scenarios and their parameter files")
    s.set_defaults(func=cmd_scenarios)
    from .sweep.cli import add_parser as add_sweep_parser
    add_sweep_parser(sub)
    return p


def cmd_scenarios(args: argparse.Namespace) -> int:
    """Every shipped scenario and fault file, one line each: name, duration, first comment."""
    from .scenarios import config_dir, scenario_path
    faults = sorted((config_dir() / "faults").glob("*.yaml"))
    paths = [scenario_path(n) for n in SCENARIOS] + faults
    for path in paths:
        scn = load_scenario(str(path), check_nodes=False)  # no cores imported to list
        about = next((ln.lstrip("# ").strip() for ln in path.read_text().splitlines()
                      if ln.startswith("#")), "")
        name = path.stem if path.parent.name == "faults" else scn.name
        print(f"{name:22s} {scn.duration_s:5.1f} s  {about[:70]}  ({path})")
    return 0


def main(argv: Optional[Sequence[str]] = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in ("analyse", "analyze"):
        from .analyse import main as analyse_main
        return analyse_main(argv[1:], prog="nfodd analyse")
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return args.func(args)
    except (CliError, ConfigError) as e:
        # ConfigError: bad node parameters found when building the cores
        print(f"nfodd: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as e:
        # graph.RunStopped (SIGTERM, SIGHUP): its one line and exit code 128 + signal
        print(f"nfodd: {str(e) or 'interrupted'}", file=sys.stderr)
        return int(getattr(e, "exit_code", 130))


if __name__ == "__main__":
    sys.exit(main())
