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
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Optional, Sequence

from nfodd_common import constants as C
from nfodd_common import topics as T
from nfodd_common.params import ConfigError

from .analysis_spec import MetricsError, analysis_spec
from .progress import Progress
from .scenarios import SCENARIOS, load_scenario


#: exit status of a run that ended in a fault (the safety supervisor retracted the head)
FAULT_EXIT_CODE = 3
#: exit status of a run that ended degraded: the AIC switched itself off (its divergence guard,
#: or an LDV dropout past its limit) and the head flew on the compensator loop
DEGRADED_EXIT_CODE = 4

RUN_EXIT_STATUS = (
    "Exit status: 0 ok; 2 error (bad arguments or scenario, a node of the graph died: the "
    "metrics of the partial bag are still written); 3 fault (the safety supervisor retracted "
    "the head and did not reload, or the head touched the disk); 4 degraded (the AIC switched "
    "itself off, the head flew on the compensator loop); 128 + N stopped by signal N (130 "
    "SIGINT, 143 SIGTERM, 129 SIGHUP: every node stopped, the bag closed). A fault or degraded "
    "run prints one line naming the cause after the bag, JSON and report are written.")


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
        """A block a signal does not cut (a write to the bag): it is raised at its end."""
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


def _write_json(path: Optional[str], scenario: str, metrics, bag_dir: Path,
                notes: Sequence[str] = ()) -> None:
    """Write the document `nfodd analyse --json` writes (metrics, not computed, notes)."""
    from .analyse import json_doc
    if not path:
        return
    doc = json_doc(scenario, metrics, notes)
    try:
        Path(path).write_text(json.dumps(doc, indent=2) + "\n")
    except OSError as exc:  # checked before the run; the disk may have filled since
        raise CliError(f"--json {path}: cannot write it: {_why(exc)} "
                       f"(the bag {bag_dir} is kept)") from None


def _partial_graph_run(args, scn, spec, out: Path, bag_dir: Path, err) -> int:
    """Analyse what the bag of a failed graph run (a node died) holds, then the error line."""
    from . import analyse as analysemod
    from .bag import BagError, read_bag
    from .metrics import compute_metrics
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
            signals, first, notes = analysemod.place_samples(data)
            metrics = compute_metrics(spec, signals, first_samples=first)
            analysemod.add_guard_metrics(metrics, analysemod.guards_in_bag(data))
        except Exception as e:  # noqa: BLE001  a partial bag: say why, keep the error line
            print(f"nfodd: no metrics from the partial bag: {' '.join(str(e).split())}",
                  file=sys.stderr)
        else:
            _write_json(args.json, scn.name, metrics, bag_dir, notes)
            argv = [str(bag_dir)]
            argv += ["--no-report"] if args.no_report else ["--report", str(out / "report")]
            analysemod.main(argv)  # its own one-line errors for what it cannot compute
    raise CliError(f"{err} (partial bag kept at {bag_dir})")


def cmd_run(args: argparse.Namespace) -> int:
    from . import analyse as analysemod
    from .bag import BagError, read_bag
    from .inprocess import build_stages
    from .metrics import (aic_degraded, aic_frozen, compute_metrics, supervisor_fault,
                          supervisor_note)

    try:
        scn = load_scenario(args.scenario, seed=args.seed, duration_s=args.duration)
        spec = analysis_spec(scn)  # the controller's mode is one the analysis knows
        build_stages(scn)  # every node parameter checked before anything runs
    except (ConfigError, MetricsError) as e:
        text = str(e)  # a scenario file's errors name the file already
        raise CliError(text if text.startswith(args.scenario) else f"{args.scenario}: {text}") \
            from None
    out = Path(args.out) if args.out else _default_out(scn.name, args.backend)
    bag_dir = out / "bag"
    if bag_dir.is_dir() and any(bag_dir.iterdir()):
        raise CliError(f"{bag_dir} already holds a bag; choose another --out")
    # every output path is checked before the run: a bad --json must not lose a run's metrics
    if bag_dir.exists() and not bag_dir.is_dir():
        raise CliError(f"{bag_dir} is a file; choose another --out")
    check_output_dir(out, "--out")
    if args.json:
        check_output_file(Path(args.json), "--json")
    print(f"nfodd: scenario {scn.name}, seed {scn.seed}, {scn.duration_s:g} s simulated, "
          f"backend {args.backend}{' (composed)' if args.composed else ''}, output {out}",
          file=sys.stderr)

    stop = _StopSignals()
    if args.backend == "inprocess":
        from .inprocess import COLUMNS, run_inprocess
        from .recording import StreamedBag
        bar = Progress("in-process")
        with stop:
            try:
                # the samples stream to the bag as they are computed (memory bounded by a window)
                with StreamedBag(scn, bag_dir, COLUMNS) as bag:
                    try:
                        def sink(k0, rows):
                            with stop.held():  # a chunk is written whole, then the signal
                                bag.rows(k0, rows)

                        result = run_inprocess(scn, progress=bar, keep_on_interrupt=True,
                                               sink=sink)
                    finally:
                        stop.raising = False  # from here on a signal waits for the bag's close
                        bar.close()
                    bag.finish(result)
            except BagError as e:  # e.g. disk full: one line, the bag cut at its last chunk
                raise CliError(str(e)) from None
            sps = [{"sample_index": k, "setpoint_nm": v, "source": src}
                   for k, v, src in result.events[T.ACCEPTED_SETPOINT]]
            ens = [{"sample_index": k, "enabled": v, "source": src}
                   for k, v, src in result.events[T.CONTROL_ENABLED]]
            guards = {t: analysemod.guard_messages(result.events[t])
                      for t, _ in analysemod.GUARD_LOOPS}
            # the metrics of the samples as the bag holds them (the run kept none)
            data = read_bag(bag_dir, exclude=analysemod.topics_not_read(spec.kind))
            signals, first, notes = analysemod.place_samples(data)
            metrics = compute_metrics(spec, signals,
                                      result.stats["supervisor"]["transitions"],
                                      setpoints=analysemod.setpoint_pairs(sps),
                                      first_samples=first)
            del signals, first
            if result.interrupted is not None:
                analysemod.add_event_metrics(metrics, spec, sps, ens)
                analysemod.add_guard_metrics(metrics, guards)
                _write_json(args.json, scn.name, metrics, bag_dir, notes)
                signum = getattr(result.interrupted, "signum", None) or 2  # plain ^C: SIGINT
                n = result.n_samples
                print(f"nfodd: {_signal_name(signum)}: run stopped at sample {n}/"
                      f"{C.samples(scn.duration_s)}, bag closed with {n} samples: {bag_dir}",
                      file=sys.stderr)
                return 128 + signum
        if stop.pending is not None:  # a signal while the bag was written: it is closed now
            analysemod.add_event_metrics(metrics, spec, sps, ens)
            analysemod.add_guard_metrics(metrics, guards)
            _write_json(args.json, scn.name, metrics, bag_dir, notes)
            print(f"nfodd: {_signal_name(stop.pending)}: stopped after the run, bag closed: "
                  f"{bag_dir}", file=sys.stderr)
            return 128 + stop.pending
        rtf, wall = result.real_time_factor, result.wall_s
    else:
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
            return _partial_graph_run(args, scn, spec, out, bag_dir, err)
        data = read_bag(g.bag_dir, exclude=analysemod.topics_not_read(spec.kind))
        for w in data.warnings:
            print(f"warning: {w}", file=sys.stderr)
        try:
            signals, first, notes = analysemod.place_samples(data)
        except analysemod.AnalyseError as e:
            raise CliError(f"{g.bag_dir}: {e}") from None
        sps = analysemod.events_in_bag(data, T.ACCEPTED_SETPOINT)
        ens = analysemod.events_in_bag(data, T.CONTROL_ENABLED)
        guards = analysemod.guards_in_bag(data)  # the guards' actions, as recorded
        metrics = compute_metrics(spec, signals, first_samples=first,
                                  setpoints=analysemod.setpoint_pairs(sps))
        wall = g.wall_s
        rtf = scn.duration_s / wall if wall > 0 else float("nan")

    analysemod.add_event_metrics(metrics, spec, sps, ens)
    analysemod.add_guard_metrics(metrics, guards)
    # degraded from the recorded guard actions (the same records in both backends)
    aic_off = aic_degraded(metrics)
    print(f"nfodd: {scn.duration_s:g} s simulated in {wall:.1f} s wall clock "
          f"(real-time factor {rtf:.2f}); bag: {bag_dir}", file=sys.stderr)
    _write_json(args.json, scn.name, metrics, bag_dir, notes)
    # The report is the bag's analysis: what a user gets from `nfodd analyse` on this run.
    argv = [str(bag_dir)]
    argv += ["--no-report"] if args.no_report else ["--report", str(out / "report")]
    rc = analysemod.main(argv, data=data)  # the bag as read above, not read again
    del data
    if rc == 0 and not args.no_report:
        print(f"nfodd: open {(out / 'report' / 'index.html').resolve()}", file=sys.stderr)
    fault = supervisor_fault(metrics)  # after the bag, metrics and report are written
    if fault:
        print(f"nfodd: fault: {fault}; bag kept at {bag_dir}", file=sys.stderr)
        return rc or FAULT_EXIT_CODE
    note = supervisor_note(metrics)
    if note:
        print(f"nfodd: note: {note}", file=sys.stderr)
    frozen = aic_frozen(metrics)
    if frozen:
        print(f"nfodd: note: {frozen}", file=sys.stderr)
    if aic_off:
        print(f"nfodd: degraded: {aic_off}; the head flew on the compensator loop; bag kept at "
              f"{bag_dir}", file=sys.stderr)
        return rc or DEGRADED_EXIT_CODE
    return rc


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="nfodd",
        description="Adaptive inverse control of a near-field optical disk drive pickup head "
                    "(ROS 2 Jazzy): run the paper's experiments and analyse recorded bags.",
        epilog="Scenarios: " + ", ".join(SCENARIOS) + ". Example: nfodd run flying-height-1650 "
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
    from .scenarios import scenario_path
    for name in SCENARIOS:
        scn = load_scenario(name, check_nodes=False)  # the cores are not imported to list
        print(f"{name:20s} {scn.duration_s:5.1f} s  {scenario_path(name)}")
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
