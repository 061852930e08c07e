"""
The node-graph backend: start the nfodd nodes as processes, wait for the bag, tear down.

:func:`run_graph` writes ``out_dir/params.yaml`` (the scenario as a ROS 2 parameter file), starts
``recorder``, ``inverse_controller``, ``adaptive_modeler``, ``ldv_sensors`` and ``plant_sim`` (the
installed console scripts, found through the ament index) in namespace /nfodd with
``use_sim_time:=true``, logs each to ``out_dir/logs/<node>.log`` and follows the recorder's
progress in its status file ``out_dir/recorder_status.json`` (:mod:`.run_status`). When the
recorder has finalised the bag (exit 0) the other nodes are stopped with SIGINT (then SIGTERM,
then SIGKILL). A node that dies early, a stalled run or a failed start
raises :class:`GraphError` (one line, naming the node, plus the tail of its log); Ctrl-C stops
the recorder first (so the bag is closed), then the rest, and re-raises KeyboardInterrupt.
With ``composed=True`` one ``composed`` process runs all five nodes on one executor.

Why a status file and not the recorder's log or its progress topic: a log line is text for
people (a reworded line silently broke progress and the wall time); a subscription to
/nfodd/flow/recorder_progress would put a DDS participant into the CLI process and, in
composed mode, make that intra-process topic go out over DDS too (an outside subscriber), so the
launcher would change what it measures; and neither carries the recorder's wall time or
whether the bag is closed. The file carries all of it, atomically replaced.
"""

from __future__ import annotations

import os
import signal
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Dict, List, Optional

from nfodd_common import constants as C

from .run_status import read_status
from .scenarios import Scenario

#: (node name, package, executable), in start order: subscribers before publishers.
NODES = (
    ("recorder", "nfodd_bringup", "recorder"),
    ("inverse_controller", "nfodd_aic", "inverse_controller"),
    ("adaptive_modeler", "nfodd_aic", "adaptive_modeler"),
    ("ldv_sensors", "nfodd_sensors", "ldv_sensors"),
    ("plant_sim", "nfodd_plant_sim", "plant_sim"),
)
COMPOSED = ("composed", "nfodd_bringup", "composed")
#: the recorder's status file in the output directory
STATUS_FILE = "recorder_status.json"


class GraphError(RuntimeError):
    """The graph run failed; ``str(err)`` is one line for the user (details in ``details``)."""

    def __init__(self, message: str, details: str = "", node: Optional[str] = None):
        super().__init__(message)
        self.details = details
        self.node = node


@dataclass
class GraphResult:
    bag_dir: Path
    wall_s: float                     # recorder: first sample to complete bag (run wall time)
    returncodes: Dict[str, Optional[int]] = field(default_factory=dict)
    total_s: float = 0.0              # launcher: start of the first process to the end of teardown
    log_dir: Optional[Path] = None


def executable(package: str, exe: str) -> Path:
    """Find the installed console script of ``package`` (what ``ros2 run package exe`` starts)."""
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_prefix
    except ImportError:  # pragma: no cover
        raise GraphError("ament_index_python is not importable: source scripts/env.sh") from None
    try:
        prefix = Path(get_package_prefix(package))
    except PackageNotFoundError:
        raise GraphError(f"package {package} is not installed (run scripts/setup.sh and source "
                         f"scripts/env.sh)") from None
    path = prefix / "lib" / package / exe
    if not path.is_file():
        raise GraphError(f"executable {path} not found (rebuild with scripts/setup.sh)")
    return path


def tail(path: Path, lines: int = 15) -> str:
    try:
        text = path.read_text(errors="replace")
    except OSError:
        return ""
    return "\n".join(text.rstrip().splitlines()[-lines:])


class _Proc:
    def __init__(self, name: str, cmd: List[str], log: Path, env: dict):
        self.name = name
        self.log = log
        self._f = open(log, "wb")
        self.p = subprocess.Popen(cmd, stdout=self._f, stderr=subprocess.STDOUT,
                                  stdin=subprocess.DEVNULL,
                                  env=env, start_new_session=True)

    def poll(self) -> Optional[int]:
        return self.p.poll()

    def signal(self, sig: int) -> None:
        if self.p.poll() is None:
            try:
                os.killpg(self.p.pid, sig)
            except (ProcessLookupError, PermissionError):
                pass

    def wait(self, timeout: float) -> bool:
        try:
            self.p.wait(timeout=max(0.0, timeout))
            return True
        except subprocess.TimeoutExpired:
            return False

    def close(self) -> None:
        try:
            self._f.close()
        except OSError:
            pass


def stop_all(procs: List[_Proc], int_timeout: float = 5.0, term_timeout: float = 3.0) -> None:
    """SIGINT -> SIGTERM -> SIGKILL, with timeouts; every process (group) is reaped."""
    steps = ((signal.SIGINT, int_timeout), (signal.SIGTERM, term_timeout), (signal.SIGKILL, 5.0))
    for sig, timeout in steps:
        alive = [p for p in procs if p.poll() is None]
        if not alive:
            break
        for p in alive:
            p.signal(sig)
        deadline = time.monotonic() + timeout
        for p in alive:
            p.wait(deadline - time.monotonic())
    for p in procs:
        # the process is gone; make sure nothing of its group outlives it
        try:
            os.killpg(p.p.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        p.close()


def run_graph(scn: Scenario, out_dir: Path, *, domain_id: Optional[int] = None,
              composed: bool = False, progress: Optional[Callable[[int, int], None]] = None,
              node_log_dir: Optional[Path] = None,
              require_recorder: bool = True, stall_timeout_s: float = 60.0,
              extra_args: Optional[Dict[str, List[str]]] = None) -> GraphResult:
    """Run ``scn`` as a ROS 2 node graph; returns when the recorder has closed the bag."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    bag_dir = out_dir / "bag"
    if bag_dir.exists() and any(bag_dir.iterdir()):
        raise GraphError(f"{bag_dir} already holds a bag; choose another output directory")
    log_dir = Path(node_log_dir) if node_log_dir is not None else out_dir / "logs"
    log_dir.mkdir(parents=True, exist_ok=True)
    params = out_dir / "params.yaml"
    params.write_text(scn.to_params_yaml())
    status_path = out_dir / STATUS_FILE
    status_path.unlink(missing_ok=True)  # a previous run's
    n_total = C.samples(scn.duration_s)

    env = dict(os.environ)
    if domain_id is not None:
        if not (0 <= int(domain_id) <= 232):
            raise GraphError(f"ROS_DOMAIN_ID must be 0..232, got {domain_id}")
        env["ROS_DOMAIN_ID"] = str(int(domain_id))
    env.setdefault("PYTHONUNBUFFERED", "1")
    env["RCUTILS_LOGGING_BUFFERED_STREAM"] = "0"

    common = ["--ros-args", "--params-file", str(params), "-p", "use_sim_time:=true"]
    if not require_recorder:
        common += ["-p", "require_recorder:=false"]
    rec_args = ["-p", f"bag_dir:={bag_dir}", "-p", f"scenario_path:={params}",
                "-p", f"status_file:={status_path}"]
    specs = [COMPOSED] if composed else list(NODES)
    cmds = []
    for name, pkg, exe in specs:
        cmd = [str(executable(pkg, exe))] + common
        if name in ("recorder", "composed"):
            cmd += rec_args
        cmd += list((extra_args or {}).get(name, []))
        cmds.append((name, cmd))

    procs: List[_Proc] = []
    t0 = time.monotonic()
    rec_name = "composed" if composed else "recorder"
    last_progress_t = time.monotonic()
    last_n = -1
    status = None
    try:
        for name, cmd in cmds:
            procs.append(_Proc(name, cmd, log_dir / f"{name}.log", env))
        by_name = {p.name: p for p in procs}
        rec = by_name[rec_name]
        if progress is not None:
            progress(0, n_total)
        while True:
            time.sleep(0.1)
            rc = rec.poll()  # before the status: a status read after the exit is the last one
            status = read_status(status_path) or status
            if status is not None and status.recorded != last_n:
                last_n, last_progress_t = status.recorded, time.monotonic()
                if progress is not None:
                    progress(min(last_n, n_total), n_total)
            if rc is not None:
                if rc != 0 or status is None or status.state != "done":
                    raise GraphError(f"node {rec_name} exited with code {rc} before the bag was "
                                     f"complete (log: {rec.log})", tail(rec.log), node=rec_name)
                break
            for p in procs:
                if p is not rec and p.poll() is not None:
                    fault = _plant_fault(by_name)
                    raise GraphError(f"node {p.name} died (exit code {p.poll()}) at sample "
                                     f"{max(last_n, 0)}/{n_total} (log: {p.log})"
                                     + (f"; plant_sim {fault}" if fault else ""), tail(p.log),
                                     node=p.name)
            if time.monotonic() - last_progress_t > stall_timeout_s:
                raise GraphError(f"no progress for {stall_timeout_s:g} s at sample "
                                 f"{max(last_n, 0)}/{n_total}; see the logs in {log_dir}",
                                 tail(rec.log), node=None)
    except KeyboardInterrupt:
        _stop_recorder_first(procs, rec_name)
        stop_all(procs)
        raise
    except GraphError:
        _stop_recorder_first(procs, rec_name)
        stop_all(procs)
        raise
    except BaseException:
        stop_all(procs)
        raise
    stop_all(procs)
    total = time.monotonic() - t0
    return GraphResult(bag_dir=bag_dir, wall_s=status.wall_s or total,
                       returncodes={p.name: p.poll() for p in procs}, total_s=total,
                       log_dir=log_dir)


#: how long (s) a node's death leaves plant_sim to park the head (its drive watchdog, then
#: its samples acknowledged) before the recorder is stopped
PLANT_FAULT_GRACE_S = 20.0


def _plant_fault(by_name: Dict[str, _Proc]) -> str:
    """Give plant_sim time to end on its drive fault; return its ``fault: ...`` line or ""."""
    plant = by_name.get("plant_sim")
    if plant is None:
        return ""
    plant.wait(PLANT_FAULT_GRACE_S)
    lines = [ln for ln in tail(plant.log, 40).splitlines() if "fault: " in ln]
    return lines[-1][lines[-1].index("fault: "):] if lines else ""


def _stop_recorder_first(procs: List[_Proc], rec_name: str) -> None:
    """SIGINT the recorder and give it time to close the bag before the rest go."""
    for p in procs:
        if p.name == rec_name and p.poll() is None:
            p.signal(signal.SIGINT)
            p.wait(10.0)
