"""Live sessions survive hiccups and node restarts (real processes over DDS).

The four nodes are started like ``ros2 run`` (the installed executables, no params file: a live
session, ``duration_s`` 0, no ``run_id``), with the AIC's phases moved early and the plant not
paced, so a session reaches control quickly on a loaded machine.

1. SIGKILL of a node of the loop (the LDV sensors, the adaptive modeler, the inverse
   controller; the plant is the session's clock: restarting it starts a new session): the plant
   sees the lost liveliness (its process gone), parks the head and holds it parked; no node
   exits; the node started again with the same command rejoins, the plant reloads the head at
   the resume sample, and the flying height returns to the setpoint (/nfodd/status: a
   one-revolution mean within 5 %, samples after the resume) with the AIC on (controlling,
   control enabled, its guard ok). The plant's drive timeout is set far out, so only
   liveliness can have caught the loss.
2. SIGSTOP of the controller, with two CPU-bound processes loading the 2-core machine, until
   the plant logged it silent for 2 s (twice the lease; less than ``liveliness_grace_s``),
   then SIGCONT: the session goes on, no park, no exit.

No fixed sleeps: every wait polls for a condition (a log line, a status message, a process
state) with a generous deadline.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest

rclpy = pytest.importorskip("rclpy")

from nfodd_bringup import graph as G  # noqa: E402
from nfodd_common import topics as T  # noqa: E402
from conditions import domain_env, ros_domain, wait_for  # noqa: E402  tests/conditions.py

DOMAIN = ros_domain("test_live_session")
NODES = (("nfodd_plant_sim", "plant_sim"), ("nfodd_sensors", "ldv_sensors"),
         ("nfodd_aic", "adaptive_modeler"), ("nfodd_aic", "inverse_controller"))
#: the parameters of each node (besides none at all): early phases, an unpaced plant whose
#: drive timeout cannot be what catches a lost node
ARGS = {
    "plant_sim": ("-p", "real_time_factor:=0.0", "-p", "drive_timeout_s:=3600.0"),
    # C_hat's weights here reach ~0.5 (control from 0.3 s), the floor of the paper's phases'
    # ~0.1; the guard's settling check (|W_c| above the floor trips) would freeze the loop as
    # it converges again after the resume
    "inverse_controller": ("-p", "identification_end_s:=0.2", "-p", "control_start_s:=0.3",
                           "-p", "guard_weight_floor:=2.0"),
    # eq. 41 throughout, as tests/live_resume.py's LIVE_PARAMS (why there)
    "adaptive_modeler": ("-p", "model_energy_memory_s:=0.0"),
}
SETPOINT_NM = 1650.0
#: "at the setpoint": the one-revolution mean of the LDV flying height within this (nm, 5 %)
AT_SETPOINT_NM = 0.05 * SETPOINT_NM


@pytest.fixture(scope="module", autouse=True)
def _domain():
    yield from domain_env(DOMAIN)


class Session:
    """The four nodes started by hand (logs in files) and a status listener."""

    def __init__(self, log_dir: Path):
        self.log_dir = log_dir
        self.procs: dict = {}
        self.logs: dict = {}
        self.env = dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN), PYTHONUNBUFFERED="1",
                        RCUTILS_LOGGING_BUFFERED_STREAM="0")
        self.env.pop("NFODD_PARENT_PID", None)
        self.status: list = []
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=DOMAIN)
        from rclpy.executors import SingleThreadedExecutor
        from nfodd_interfaces.msg import Status
        self.node = rclpy.create_node("live_session_listener", context=self.ctx)
        self.node.create_subscription(Status, T.STATUS, self.status.append, 10)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)

    def start(self, exe: str, tag: str = "") -> subprocess.Popen:
        pkg = dict((e, p) for p, e in NODES)[exe]
        args = ARGS.get(exe, ())
        log = self.log_dir / f"{exe}{tag}.log"
        with open(log, "wb") as f:
            p = subprocess.Popen([str(G.executable(pkg, exe)), *(("--ros-args",) + args
                                                                 if args else ())],
                                 stdout=f, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                 env=self.env)
        self.procs[exe], self.logs[exe] = p, log
        return p

    def log(self, exe: str) -> str:
        return self.logs[exe].read_text(errors="replace")

    def ended(self) -> str:
        return "\n".join(f"{n} ended (exit code {p.returncode}):\n{self.log(n)[-1500:]}"
                         for n, p in self.procs.items() if p.poll() is not None)

    def until(self, condition, what: str, timeout_s: float = 600.0) -> None:
        def check():
            self.ex.spin_once(timeout_sec=0.05)
            assert not self.ended(), self.ended()
            return condition()
        try:
            wait_for(check, timeout_s=timeout_s, what=what)
        except AssertionError as exc:
            last = [(m.sample_index, m.phase, round(m.flying_height_mean_nm, 1), m.guard_state)
                    for m in self.status[-3:]]
            raise AssertionError(f"{exc} (the last status: {last})") from None

    def at_setpoint_after(self, sample: int) -> bool:
        """A status of a sample after ``sample``: the AIC on, its mean at the setpoint."""
        return any(s.sample_index > sample and s.phase == "controlling" and s.control_enabled
                   and s.guard_state == "ok"
                   and abs(s.flying_height_mean_nm - SETPOINT_NM) < AT_SETPOINT_NM
                   for s in self.status[-20:])

    def close(self) -> dict:
        codes = {}
        for p in self.procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for n, p in self.procs.items():
            try:
                codes[n] = p.wait(timeout=120)
            except subprocess.TimeoutExpired:
                p.kill()
                codes[n] = p.wait(timeout=30)
        self.ex.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.ctx)
        return codes


#: the session is taken as settled at its setpoint from a status after this sample (0.7 s of
#: control: the loop converged, its weights settled)
SETTLED_SAMPLE = 10000


def _started(tmp_path) -> Session:
    s = Session(tmp_path)
    for _, exe in NODES:
        s.start(exe)
    s.until(lambda: s.at_setpoint_after(SETTLED_SAMPLE), "the live session at its setpoint")
    return s


@pytest.mark.parametrize("victim", ["ldv_sensors", "adaptive_modeler", "inverse_controller"])
def test_a_killed_node_parks_the_head_and_rejoins_when_started_again(tmp_path, victim):
    s = _started(tmp_path)
    try:
        pid = s.procs[victim].pid
        s.procs[victim].kill()
        s.procs[victim].wait(timeout=30)
        del s.procs[victim]
        plant = lambda: s.log("plant_sim")  # noqa: E731
        s.until(lambda: "holding: head parked" in plant(), "the plant to hold the head parked")
        fault = [ln for ln in plant().splitlines() if "drive fault at sample" in ln]
        assert len(fault) == 1, plant()[-3000:]
        # (the controller is also the drive's publisher: "the publisher of ... (NODE) lost ...")
        assert re.search(rf"\b{victim}\)? lost its liveliness \(process {pid} is gone",
                         fault[0]), fault[0]
        held = re.search(r"holding: head parked at sample (\d+)", plant())
        assert held is not None and int(held.group(1)) % 100 == 0, plant()[-2000:]
        # the survivors wait: nobody exits (until() asserts it) while the victim is away
        s.start(victim, "_again")
        s.until(lambda: f"{victim} rejoined: every node acknowledged; reloading the head"
                in plant(), f"{victim} to rejoin and the plant to reload the head")
        resumed = int(re.search(r"epoch 1 starts at sample (\d+)", plant()).group(1))
        assert resumed == int(held.group(1))
        assert f"epoch 1: resuming at sample {resumed}" in s.log(victim)
        assert "rejoining the live session" in s.log(victim)
        s.until(lambda: s.at_setpoint_after(resumed + 5000),
                "the flying height back at the setpoint after the resume")
        assert "supervisor: reloading -> degraded" in plant()
        ctrl = s.log("inverse_controller")
        assert "guard: " not in ctrl[ctrl.find(f"epoch 1: resuming at sample {resumed}"):], \
            ctrl[-3000:]
        said = {"ldv_sensors": "the LDV zeroes where the session's did",
                "adaptive_modeler": "P_hat starts from the controller's model copy",
                "inverse_controller": "C_hat starts from zero on the modeler's model"}[victim]
        assert said in s.log(victim), s.log(victim)[-3000:]
    finally:
        codes = s.close()
    for name, rc in codes.items():
        text = s.log(name)
        assert "Traceback" not in text, text[-3000:]
        assert rc == 0, f"{name} exit code {rc}:\n{text[-3000:]}"


def _state(pid: int) -> str:
    return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]


#: a CPU-bound process (the load of the stall test), bounded: it ends itself after an hour
BUSY = "import time\nt = time.monotonic() + 3600\nwhile time.monotonic() < t: pass\n"


def test_a_stalled_controller_does_not_end_the_session(tmp_path):
    s = _started(tmp_path)
    load = [subprocess.Popen([sys.executable, "-c", BUSY]) for _ in range(2)]
    try:
        pid = s.procs["inverse_controller"].pid
        os.kill(pid, signal.SIGSTOP)
        wait_for(lambda: _state(pid) in ("T", "t"), what="the controller stopped")
        # stopped until the plant logged it silent for 2 s (twice its liveliness lease)
        s.until(lambda: "inverse_controller missed its liveliness lease" in s.log("plant_sim"),
                "the plant to see the controller silent")
        os.kill(pid, signal.SIGCONT)
        before = max(m.sample_index for m in s.status)
        s.until(lambda: s.at_setpoint_after(before + 5000),
                "the session going on at the setpoint after SIGCONT")
        assert "drive fault" not in s.log("plant_sim")
        assert "holding:" not in s.log("plant_sim")
    finally:
        for p in load:
            p.kill()
            p.wait(timeout=30)
        codes = s.close()
    for name, rc in codes.items():
        assert rc == 0, f"{name} exit code {rc}:\n{s.log(name)[-3000:]}"
