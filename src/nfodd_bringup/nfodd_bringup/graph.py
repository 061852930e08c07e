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
The node-graph backend: start the nfodd nodes as processes, wait for the bag, tear down.

:func:`run_graph` writes ``out_dir/params.yaml`` (the scenario as a ROS 2 parameter file), starts
``recorder``, ``inverse_controller``, ``adaptive_modeler``, ``ldv_sensors`` and ``plant_sim`` (the
installed console scripts, found through the ament index) in namespace /nfodd with
``use_sim_time:=true``, ``require_recorder:=true`` (an experiment loses no sample from sample
0; a node started by hand does not wait for a recorder) and ``real_time_factor:=0.0`` (as fast
as the graph can; a hand-started plant paces to the wall clock; ``real_time_factor`` of
:func:`run_graph` sets another), logs each to ``out_dir/logs/<node>.log`` and follows the
recorder's progress in its status file ``out_dir/recorder_status.json`` (:mod:`.run_status`).
When the recorder has finalised the bag (exit 0) the other nodes are stopped with SIGINT (then
SIGTERM, then SIGKILL). A node that dies early, a stalled run or a failed start raises
:class:`GraphError` (one line, naming the node, plus the tail of its log). When a node died,
plant_sim is first given time to park the head on its drive fault, and the recorder to write
what the surviving nodes published (its per-topic counts standing still), so the bag keeps
the retract and the park before the recorder is stopped. Ctrl-C stops the
recorder first (so the bag is closed), then the rest, and re-raises KeyboardInterrupt.
With ``composed=True`` one ``composed`` process runs all five nodes on one executor.

The launcher owns its children. SIGTERM and SIGHUP of the launcher (when it runs in the main
thread) are handled like Ctrl-C: the recorder closes the bag, every node is stopped, and
:class:`RunStopped` (a KeyboardInterrupt with ``exit_code`` 128 + signal and a one-line
message) is raised. Every child gets ``NFODD_PARENT_PID`` (the launcher's pid): the node
runner arms ``PR_SET_PDEATHSIG`` (SIGTERM) and checks its parent pid on a steady timer, so
even after SIGKILL of the launcher the nodes stop (the recorder closing the bag) and exit 1.
Every node of a run gets the run's ``run_id`` (a fresh ``run-<uuid4 hex>``); before starting
anything the launcher refuses a domain that already has nodes in /nfodd (:func:`stale_nodes`).
``wrap`` starts a node under a command prefix (``ip netns exec NS``, ``env VAR=...``): the
prefix must exec the node in place, so its pid and parent stay the launcher's (both of those
do), and the domain is checked under each prefix too (the node's network may differ).

Why a status file and not the recorder's log or its progress topic: a log line is text for
people (a reworded line silently broke progress and the wall time); a subscription to
/nfodd/flow/recorder_progress would put a DDS participant into the CLI process and, in
composed mode, make that intra-process topic go out over DDS too (an outside subscriber), so the
launcher would change what it measures; and neither carries the recorder's wall time or
whether the bag is closed. The file carries all of it, atomically replaced.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Dict, List, Optional

from nfodd_common import constants as C
from nfodd_common import topics as T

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


#: how long (s) :func:`stale_nodes` waits for DDS discovery to show nodes of /nfodd (on an
#: idle machine a live node shows within ~0.5 s; 2 s missed one on a loaded 2-core machine)
STALE_CHECK_S = 3.0


class RunStopped(KeyboardInterrupt):
    """A signal stopped the run: every node stopped, the bag closed (one-line message)."""

    def __init__(self, signum: int, message: str = ""):
        super().__init__(message)
        self.signum = int(signum)
        self.exit_code = 128 + self.signum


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
    run_id: str = ""                  # the id every node of the run was given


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


def stale_nodes(domain_id: Optional[int] = None, wait_s: float = STALE_CHECK_S) -> List[str]:
    """
    Return the nodes in namespace /nfodd that ROS_DOMAIN_ID ``domain_id`` already has.

    A short-lived rclpy context polls ``get_node_names_and_namespaces()`` every 50 ms until a
    node of /nfodd shows or ``wait_s`` has passed. DDS discovery has no "complete" event: a
    new participant learns of the others from their announcements (Fast DDS sends its first
    ones at 100 ms intervals, then every few seconds), so an empty answer is only believed
    after a bounded wait; an answer with nodes returns at once. The context is shut down
    before any node starts, so the run itself has no participant in the launcher.
    """
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    ctx = rclpy.Context()
    kw = {} if domain_id is None else {"domain_id": int(domain_id)}
    rclpy.init(context=ctx, signal_handler_options=SignalHandlerOptions.NO, **kw)
    try:
        node = rclpy.create_node(f"nfodd_launcher_check_{os.getpid()}", context=ctx,
                                 enable_rosout=False, start_parameter_services=False)
        try:
            deadline = time.monotonic() + wait_s
            while True:
                found = sorted(f"{ns.rstrip('/')}/{name}"
                               for name, ns in node.get_node_names_and_namespaces()
                               if ns.rstrip("/") == T.NAMESPACE)
                if found or time.monotonic() >= deadline:
                    return found
                time.sleep(0.05)
        finally:
            node.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)


_STALE_CHECK_CODE = ("import json, sys; from nfodd_bringup.graph import stale_nodes; "
                     "print(json.dumps(stale_nodes(int(sys.argv[1]))))")


def stale_nodes_under(prefixes: List[List[str]], domain_id: int,
                      env: Optional[dict] = None) -> List[str]:
    """
    Return :func:`stale_nodes` of ``domain_id`` as seen under each command prefix.

    The prefix ``[]`` is this process; any other runs the check in a child started under it
    (``ip netns exec NS``: another network, another set of DDS peers), all children at once.
    """
    wrapped = [q for q in prefixes if q]
    checks = [subprocess.Popen(q + [sys.executable, "-c", _STALE_CHECK_CODE, str(domain_id)],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               stdin=subprocess.DEVNULL, env=env, text=True) for q in wrapped]
    try:
        found = set(stale_nodes(domain_id)) if [] in prefixes else set()
        for prefix, p in zip(wrapped, checks):
            try:
                out, err = p.communicate(timeout=STALE_CHECK_S + 60.0)
            except subprocess.TimeoutExpired:
                p.kill()
                out, err = p.communicate()
            try:
                found.update(json.loads(out.strip().splitlines()[-1]))
            except (ValueError, IndexError):
                why = (err.strip().splitlines() or ["no answer"])[-1]
                raise GraphError(f"cannot check ROS_DOMAIN_ID {domain_id} under "
                                 f"'{' '.join(prefix)}': {why}", err) from None
    finally:
        for p in checks:
            if p.poll() is None:
                p.kill()
                p.communicate()
    return sorted(found)


def _domain_of(env: dict) -> int:
    try:
        return int(env.get("ROS_DOMAIN_ID", "") or 0)
    except ValueError:
        return 0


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
              real_time_factor: float = 0.0, stall_timeout_s: float = 60.0,
              extra_args: Optional[Dict[str, List[str]]] = None,
              check_domain: bool = True, run_id: Optional[str] = None,
              wrap: Optional[Dict[str, List[str]]] = None) -> GraphResult:
    """
    Run ``scn`` as a ROS 2 node graph; returns when the recorder has closed the bag.

    ``check_domain``: refuse (GraphError) when the domain already has nodes in /nfodd.
    ``run_id``: the run's id given to every node (default: a new ``run-<uuid4 hex>``).
    ``wrap``: a command prefix per node name, e.g. ``{"plant_sim": ["ip", "netns", "exec",
    "ns1"]}``; it must exec the node in place (see the module docstring).
    ``real_time_factor``: the plant's pacing (0: as fast as possible; 1.0: real time).
    """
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
    if scn.duration_s <= 0:
        raise GraphError(f"scenario {scn.name}: duration_s {scn.duration_s:g} (0: unbounded, for "
                         "nodes started by hand): a graph run needs a duration")
    n_total = C.samples(scn.duration_s)

    env = dict(os.environ)
    if domain_id is not None:
        if not (0 <= int(domain_id) <= 232):
            raise GraphError(f"ROS_DOMAIN_ID must be 0..232, got {domain_id}")
        env["ROS_DOMAIN_ID"] = str(int(domain_id))
    env.setdefault("PYTHONUNBUFFERED", "1")
    env["RCUTILS_LOGGING_BUFFERED_STREAM"] = "0"
    env["NFODD_PARENT_PID"] = str(os.getpid())  # the children stop when the launcher is gone
    specs = [COMPOSED] if composed else list(NODES)
    wrap = {name: list(prefix) for name, prefix in (wrap or {}).items()}
    unknown = sorted(set(wrap) - {name for name, _, _ in specs})
    if unknown:
        raise GraphError(f"wrap names no node of this run: {', '.join(unknown)}")
    if check_domain:
        prefixes: List[List[str]] = []
        for name, _, _ in specs:
            if wrap.get(name, []) not in prefixes:
                prefixes.append(wrap.get(name, []))
        found = stale_nodes_under(prefixes, _domain_of(env), env)
        if found:
            shown = ", ".join(found[:5]) + (", ..." if len(found) > 5 else "")
            raise GraphError(f"ROS_DOMAIN_ID {_domain_of(env)} already has nfodd nodes "
                             f"({shown}): stop them or pick another domain (ROS_DOMAIN_ID)")
    run_id = run_id or f"run-{uuid.uuid4().hex}"

    # the experiment's settings, explicit: a node's defaults are those of a node started by hand
    common = ["--ros-args", "--params-file", str(params), "-p", "use_sim_time:=true",
              "-p", f"run_id:={run_id}", "-p", "require_recorder:=true"]
    pacing = ["-p", f"real_time_factor:={float(real_time_factor)!r}"]
    rec_args = ["-p", f"bag_dir:={bag_dir}", "-p", f"scenario_path:={params}",
                "-p", f"status_file:={status_path}"]
    cmds = []
    for name, pkg, exe in specs:
        cmd = wrap.get(name, []) + [str(executable(pkg, exe))] + common
        if name in ("recorder", "composed"):
            cmd += rec_args
        if name in ("plant_sim", "composed"):
            cmd += pacing
        cmd += list((extra_args or {}).get(name, []))
        cmds.append((name, cmd))

    procs: List[_Proc] = []
    t0 = time.monotonic()
    rec_name = "composed" if composed else "recorder"
    last_progress_t = time.monotonic()
    last_n = -1
    status = None
    stopping: list = []

    def on_signal(signum, frame):  # noqa: ARG001
        if not stopping:  # once: the teardown itself is not interrupted again
            stopping.append(signum)
            raise RunStopped(signum)

    handled = (signal.SIGTERM, signal.SIGHUP)
    old_handlers = {}
    if threading.current_thread() is threading.main_thread():
        old_handlers = {sig: signal.signal(sig, on_signal) for sig in handled}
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
                    if status is not None and status.error:  # e.g. disk full: path and bytes
                        raise GraphError(f"{rec_name}: {status.error}", tail(rec.log),
                                         node=rec_name)
                    raise GraphError(f"node {rec_name} exited with code {rc} before the bag was "
                                     f"complete (log: {rec.log})", tail(rec.log), node=rec_name)
                break
            for p in procs:
                if p is not rec and p.poll() is not None:
                    fault = _plant_fault(by_name)
                    _drain_recorder(rec, status_path, _published(fault))
                    raise GraphError(f"node {p.name} died (exit code {p.poll()}) at sample "
                                     f"{max(last_n, 0)}/{n_total}{_refusal(p)} (log: {p.log})"
                                     + (f"; plant_sim {fault}" if fault else ""), tail(p.log),
                                     node=p.name)
            if time.monotonic() - last_progress_t > stall_timeout_s:
                raise GraphError(f"no progress for {stall_timeout_s:g} s at sample "
                                 f"{max(last_n, 0)}/{n_total}; see the logs in {log_dir}",
                                 tail(rec.log), node=None)
    except KeyboardInterrupt as exc:  # RunStopped (SIGTERM, SIGHUP) or a plain ^C (SIGINT)
        signum = getattr(exc, "signum", signal.SIGINT)
        stopping.append(signum)
        _stop_recorder_first(procs, rec_name)
        stop_all(procs)
        st = read_status(status_path)
        got = f"{st.recorded}/{st.total} samples" if st is not None else "no samples"
        raise RunStopped(signum, f"{signal.Signals(signum).name}: every node stopped, "
                                 f"bag closed with {got}: {bag_dir}") from None
    except GraphError:
        stopping.append(0)
        _stop_recorder_first(procs, rec_name)
        stop_all(procs)
        raise
    except BaseException:
        stopping.append(0)
        stop_all(procs)
        raise
    finally:
        for sig, old in old_handlers.items():
            signal.signal(sig, old)
    stopping.append(0)
    stop_all(procs)
    total = time.monotonic() - t0
    return GraphResult(bag_dir=bag_dir, wall_s=status.wall_s or total,
                       returncodes={p.name: p.poll() for p in procs}, total_s=total,
                       log_dir=log_dir, run_id=run_id)


#: how long (s) a node's death leaves plant_sim to park the head (its drive watchdog, then
#: its samples acknowledged) before the recorder is stopped
PLANT_FAULT_GRACE_S = 45.0  # > plant_sim_node.FAULT_ACK_TIMEOUT_S (15 s) + a slow park


def _plant_fault(by_name: Dict[str, _Proc]) -> str:
    """Give plant_sim time to end on its drive fault; return its ``fault: ...`` line or ""."""
    plant = by_name.get("plant_sim")
    if plant is None:
        return ""
    plant.wait(PLANT_FAULT_GRACE_S)
    lines = [ln for ln in tail(plant.log, 40).splitlines() if "fault: " in ln]
    return lines[-1][lines[-1].index("fault: "):] if lines else ""


#: a recorder whose per-topic counts stood still this long (s) has everything still coming
DRAIN_QUIET_S = 2.0
#: the longest (s) the launcher waits for the recorder to write the survivors' last samples
DRAIN_LIMIT_S = 30.0


def _published(fault: str) -> int:
    """Return N from plant_sim's ``...; N samples published`` fault line, 0 if it has none."""
    m = re.search(r"(\d+) samples published", fault)
    return int(m.group(1)) if m else 0


def _drain_recorder(rec: _Proc, status_path: Path, published: int) -> None:
    """
    Wait until the recorder has written what the surviving nodes published, before it stops.

    A node died: its topics stop, the others' last samples (up to plant_sim's ``published``)
    may still be in the recorder's queues. Done when a topic reached ``published`` and no
    count moved for DRAIN_QUIET_S, or after DRAIN_LIMIT_S; a recorder slow on a loaded
    machine keeps moving its counts and is waited for.
    """
    deadline = time.monotonic() + DRAIN_LIMIT_S
    last, still_since = None, time.monotonic()
    while rec.poll() is None and time.monotonic() < deadline:
        st = read_status(status_path)
        counts = st.counts if st is not None else {}
        if counts != last:
            last, still_since = counts, time.monotonic()
        elif (time.monotonic() - still_since >= DRAIN_QUIET_S
              and max(counts.values(), default=0) >= published):
            return
        time.sleep(0.1)


def _refusal(p: _Proc) -> str:
    """Return ``": refusing to join: ..."`` if the node refused the run (membership), or ""."""
    lines = [ln for ln in tail(p.log, 40).splitlines() if "refusing to join: " in ln]
    return ": " + lines[-1][lines[-1].index("refusing to join: "):] if lines else ""


def _stop_recorder_first(procs: List[_Proc], rec_name: str) -> None:
    """SIGINT the recorder and give it time to close the bag before the rest go."""
    for p in procs:
        if p.name == rec_name and p.poll() is None:
            p.signal(signal.SIGINT)
            p.wait(10.0)
