"""The node-graph backend: start the nfodd nodes as processes, wait for the bag, tear down.

:func:`run_graph` writes ``out_dir/params.yaml`` (the scenario as a ROS 2 parameter file), starts
``recorder``, ``inverse_controller``, ``adaptive_modeler``, ``ldv_sensors`` and ``plant_sim`` (the
installed console scripts, found through the ament index) in namespace /nfodd with
``use_sim_time:=true``, logs each to ``out_dir/logs/<node>.log`` and follows the recorder's
progress. When the recorder has finalised the bag (exit 0) the other nodes are stopped with
SIGINT (then SIGTERM, then SIGKILL). A node that dies early, a stalled run or a failed start
raises :class:`GraphError` (one line, naming the node, plus the tail of its log); Ctrl-C stops
the recorder first (so the bag is closed), then the rest, and re-raises KeyboardInterrupt.
With ``composed=True`` one ``composed`` process runs all five nodes on one executor.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Dict, List, Optional

from nfodd_common import constants as C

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

_PROGRESS = re.compile(rb"recorded (\d+)/(\d+) samples")
_WALL = re.compile(rb"bag closed: .* \(wall ([0-9.]+) s")


class GraphError(RuntimeError):
    """The graph run failed; ``str(err)`` is one line for the user (details in ``details``)."""

    def __init__(self, message: str, details: str = "", node: Optional[str] = None):
        super().__init__(message)
        self.details = details
        self.node = node


@dataclass
class GraphResult:
    bag_dir: Path
    wall_s: float                     # recorder: first sample to complete bag (the run's wall time)
    returncodes: Dict[str, Optional[int]] = field(default_factory=dict)
    total_s: float = 0.0              # launcher: start of the first process to the end of teardown
    log_dir: Optional[Path] = None


def executable(package: str, exe: str) -> Path:
    """The installed console script of ``package`` (what ``ros2 run package exe`` starts)."""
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
        self.p = subprocess.Popen(cmd, stdout=self._f, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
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
    for sig, timeout in ((signal.SIGINT, int_timeout), (signal.SIGTERM, term_timeout), (signal.SIGKILL, 5.0)):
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


def run_graph(scn: Scenario, out_dir: Path, *, domain_id: Optional[int] = None, composed: bool = False,
              progress: Optional[Callable[[int, int], None]] = None, node_log_dir: Optional[Path] = None,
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
    rec_args = ["-p", f"bag_dir:={bag_dir}", "-p", f"scenario_path:={params}"]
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
    rec_log = log_dir / f"{rec_name}.log"
    seen = 0
    last_progress_t = time.monotonic()
    last_n = -1
    record_wall: Optional[float] = None
    try:
        for name, cmd in cmds:
            procs.append(_Proc(name, cmd, log_dir / f"{name}.log", env))
        by_name = {p.name: p for p in procs}
        rec = by_name[rec_name]
        if progress is not None:
            progress(0, n_total)
        while True:
            time.sleep(0.1)
            # progress from the recorder's log
            try:
                with open(rec_log, "rb") as f:
                    f.seek(seen)
                    chunk = f.read()
            except OSError:
                chunk = b""
            if chunk:
                cut = chunk.rfind(b"\n") + 1
                seen += cut
                text = chunk[:cut]
                found = _PROGRESS.findall(text)
                if found:
                    n = int(found[-1][0])
                    if n != last_n:
                        last_n, last_progress_t = n, time.monotonic()
                        if progress is not None:
                            progress(min(n, n_total), n_total)
                m = _WALL.findall(text)
                if m:
                    record_wall = float(m[-1])
            rc = rec.poll()
            if rc is not None:
                if rc != 0:
                    raise GraphError(f"node {rec_name} exited with code {rc} before the bag was complete "
                                     f"(log: {rec.log})", tail(rec.log), node=rec_name)
                break
            for p in procs:
                if p is not rec and p.poll() is not None:
                    raise GraphError(f"node {p.name} died (exit code {p.poll()}) at sample "
                                     f"{max(last_n, 0)}/{n_total} (log: {p.log})", tail(p.log), node=p.name)
            if time.monotonic() - last_progress_t > stall_timeout_s:
                raise GraphError(f"no progress for {stall_timeout_s:g} s at sample {max(last_n, 0)}/{n_total}; "
                                 f"see the logs in {log_dir}", tail(rec.log), node=None)
        if progress is not None:
            progress(n_total, n_total)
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
    # one last look at the recorder's closing line
    if record_wall is None:
        m = _WALL.findall(rec_log.read_bytes() if rec_log.exists() else b"")
        record_wall = float(m[-1]) if m else None
    return GraphResult(bag_dir=bag_dir, wall_s=record_wall if record_wall else total,
                       returncodes={p.name: p.poll() for p in procs}, total_s=total, log_dir=log_dir)


def _stop_recorder_first(procs: List[_Proc], rec_name: str) -> None:
    """SIGINT the recorder and give it time to close the bag before the rest go."""
    for p in procs:
        if p.name == rec_name and p.poll() is None:
            p.signal(signal.SIGINT)
            p.wait(10.0)
