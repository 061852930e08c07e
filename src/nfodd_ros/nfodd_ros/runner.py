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

"""The standard ``main()`` of the nfodd executables: init, build, spin, shut down cleanly."""

from __future__ import annotations

import ctypes
import os
import signal
import sys
import time
from typing import Callable, Optional, Sequence

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.experimental import EventsExecutor
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future

from nfodd_common.params import ConfigError

from .bus import IntraProcessBus
from .node import Node


#: environment variable the nfodd launcher sets in its children: its own pid. A node that
#: finds its parent gone (PR_SET_PDEATHSIG, or the pid check on a steady timer) stops with
#: exit code 1. Nodes started by hand or by ``ros2 launch`` do not have it and are unaffected.
PARENT_PID_ENV = "NFODD_PARENT_PID"
_PR_SET_PDEATHSIG = 1


def launcher_pid() -> Optional[int]:
    """Return the launcher's pid from :data:`PARENT_PID_ENV`, or None (not started by it)."""
    text = os.environ.get(PARENT_PID_ENV, "")
    try:
        pid = int(text)
    except ValueError:
        return None
    return pid if pid > 1 else None


def parent_gone(pid: Optional[int]) -> bool:
    """Whether the launcher ``pid`` is no longer this process's parent."""
    return pid is not None and os.getppid() != pid


def set_parent_death_signal(sig: int = signal.SIGTERM) -> bool:
    """
    Ask the kernel for ``sig`` when the parent exits (Linux ``PR_SET_PDEATHSIG``).

    The signal fires when the parent *thread* that forked this process ends; the launcher
    starts its children from the thread that waits for them. Returns False where prctl is
    not available (the pid check on the steady timer still applies).
    """
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


class NodeExit(Exception):
    """Raised by node construction to exit with a code after a log line."""

    def __init__(self, code: int, message: str = ""):
        super().__init__(message)
        self.code = code


def log_cost(nodes: Sequence[Node], name: str) -> None:
    """One line at the end of a run: the process's CPU per sample (the benchmark reads it)."""
    d = next((n.diag for n in nodes if n.diag is not None), None)
    if d is None:
        return
    d.update()
    print(f"[{name}] cost: {d.cpu_us_per_sample:.0f} us CPU per sample (process, all threads), "
          f"real-time factor {d.rtf:.3f}", file=sys.stderr)


def run_nodes(factories: Sequence[Callable[[], Node]], args: Optional[list] = None,
              name: str = "nfodd", bus: Optional[IntraProcessBus] = None) -> int:
    """
    Init rclpy, build the nodes, spin one EventsExecutor, shut down; returns the exit code.

    Each factory builds one :class:`~nfodd_ros.node.Node` (after ``rclpy.init``). A node may
    set ``node.exit_code`` and complete ``node.done`` to end the process; SIGINT/SIGTERM end it
    with exit 0; either way every node's ``finish()`` runs. A ConfigError while building a node
    is one log line and exit code 2. ``bus``: the composed process's intra-process bus (the
    nodes were built with it), given the executor to yield to.
    """
    args = list(sys.argv if args is None else args)
    parent = launcher_pid()
    if parent is not None:
        set_parent_death_signal(signal.SIGTERM)
        if parent_gone(parent):  # the launcher died before the death signal was armed
            print(f"[{name}] launcher (pid {parent}) is gone: not starting", file=sys.stderr)
            return 1
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as exc:  # noqa: BLE001  bad --ros-args
        print(f"[{name}] error: cannot initialise ROS: {exc}", file=sys.stderr)
        return 2
    stop = Future()

    def on_signal(signum, frame):  # noqa: ARG001
        if not stop.done():
            stop.set_result(signum)

    old_int = signal.signal(signal.SIGINT, on_signal)
    old_term = signal.signal(signal.SIGTERM, on_signal)
    lost_parent = []

    def check_parent() -> None:
        if parent_gone(parent) and not lost_parent:
            lost_parent.append(True)
            print(f"[{name}] launcher (pid {parent}) is gone: stopping", file=sys.stderr)
            if not stop.done():
                stop.set_result("parent")
    nodes: list = []
    executor = None
    try:
        try:
            for f in factories:
                nodes.append(f())
        except ConfigError as exc:
            print(f"[{name}] configuration error: {exc}", file=sys.stderr)
            return 2
        except NodeExit as exc:
            if str(exc):
                print(f"[{name}] {exc}", file=sys.stderr)
            return exc.code
        executor = EventsExecutor()
        if bus is not None:
            bus.executor = executor
        for n in nodes:
            executor.add_node(n)
            n.done.add_done_callback(lambda f: (stop.done() or stop.set_result("done")))
        # a SIGINT arriving inside the C++ spin only sets the flag; poll it with a short timeout
        # (the same loop checks the launcher, every 0.2 s of wall clock)
        while not stop.done():
            executor.spin_until_future_complete(stop, timeout_sec=0.2)
            if parent is not None:
                check_parent()
        if parent is not None and stop.result() == signal.SIGTERM:
            # maybe the death signal: it fires as the launcher's threads exit, while the
            # kernel may still show one of them as the parent; let the exit complete
            deadline = time.monotonic() + 1.0
            while not parent_gone(parent) and time.monotonic() < deadline:
                time.sleep(0.01)
            check_parent()
        log_cost(nodes, name)
        rc = 1 if lost_parent else 0
        for n in nodes:
            rc = max(rc, int(n.exit_code or 0))
            n.finish()
        return rc
    except (KeyboardInterrupt, ExternalShutdownException):
        for n in nodes:
            try:
                n.finish()
            except Exception:  # noqa: BLE001
                pass
        return 0
    finally:
        signal.signal(signal.SIGINT, old_int)
        signal.signal(signal.SIGTERM, old_term)
        try:
            if executor is not None:
                executor.shutdown(timeout_sec=1.0)
            for n in nodes:
                n.destroy_node()
        except Exception:  # noqa: BLE001
            pass
        if rclpy.ok():
            try:
                rclpy.shutdown()
            except Exception:  # noqa: BLE001
                pass


def main_for(factory: Callable[[], Node], name: str) -> None:
    """Run a single-node executable (its ``main``)."""
    sys.exit(run_nodes([factory], name=name))
