"""Live operation: nodes started by hand behave like ROS 2 nodes.

1. the four nodes started as processes with no arguments (``ros2 run`` style) stream: a
   subscriber gets flying-height samples, so does a subscriber that comes late; a hand-started
   nfodd recorder that comes late joins the running graph and records from then on: SIGINT, a
   finalised bag whose samples (placed by the publishers' sequence numbers) are the in-process
   run's at the same samples, and ``nfodd analyse`` reads it (late start said, no traceback);
2. the composed graph with no duration (``duration_s`` 0: unbounded) paced at the default
   real-time factor 1.0: the plant's /diagnostics report the target and an achieved factor that
   never exceeds it, the samples equal the in-process run's bit for bit (pacing only delays),
   and SIGINT stops it cleanly with a finalised bag (read_bag; rosbags if installed); a late
   nfodd recorder refuses it in one line (its topics' message numbers are not its samples);
3. an unbounded run of separate processes recorded by the nfodd recorder (the nodes started
   with ``require_recorder:=true``, the docs/live-operation.md recipe): SIGINT, a finalised bag from sample 0.

No fixed sleeps and no wall-clock duration assertions: every wait polls for its condition with a
generous deadline (a loaded 2-core machine runs the process graph at ~0.01-0.1x real time); the
"within 5 % of wall time over 10 s" figure is a benchmark (benchmarks/bench_graph.py
--real-time-factor 1).
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from nfodd_bringup import analyse  # noqa: E402
from nfodd_bringup import graph as G  # noqa: E402
from nfodd_bringup.bag import read_bag  # noqa: E402
from nfodd_bringup.inprocess import COLUMNS, run_inprocess  # noqa: E402
from nfodd_bringup.run_status import read_status  # noqa: E402
from nfodd_bringup.scenarios import Scenario  # noqa: E402
from nfodd_common import constants as C  # noqa: E402
from nfodd_common import topics as T  # noqa: E402
from conditions import domain_env, ros_domain, wait_for  # noqa: E402  tests/conditions.py

DOMAIN = ros_domain("test_live")  # this module's own, isolated from other runs on this machine
#: the four nodes a user starts by hand, in docs/live-operation.md's order
NODES = (("nfodd_plant_sim", "plant_sim"), ("nfodd_sensors", "ldv_sensors"),
         ("nfodd_aic", "adaptive_modeler"), ("nfodd_aic", "inverse_controller"))


@pytest.fixture(scope="module", autouse=True)
def _domain():
    yield from domain_env(DOMAIN)


class Procs:
    """Processes started like ``ros2 run`` (the installed executables), logs in files."""

    def __init__(self, log_dir: Path):
        self.log_dir = log_dir
        self.procs: dict = {}
        self.env = dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN), PYTHONUNBUFFERED="1",
                        RCUTILS_LOGGING_BUFFERED_STREAM="0")
        self.env.pop("NFODD_PARENT_PID", None)  # started by hand, not by the nfodd launcher

    def start(self, package: str, exe: str, *args: str) -> subprocess.Popen:
        log = open(self.log_dir / f"{exe}.log", "wb")
        p = subprocess.Popen([str(G.executable(package, exe)), *args], stdout=log,
                             stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=self.env)
        log.close()
        self.procs[exe] = p
        return p

    def log(self, exe: str) -> str:
        return (self.log_dir / f"{exe}.log").read_text(errors="replace")

    def ended(self, *names: str) -> str:
        """
        Return each of ``names`` (all if none) that ended: exit code and its log's tail.

        "" while they all run; the assertion message when one died (the whole failure in a
        few lines: which process, how, its last words).
        """
        names = names or tuple(self.procs)
        return "\n".join(f"{n} ended (exit code {self.procs[n].returncode}):\n"
                         f"{self.log(n)[-1500:]}" for n in names
                         if self.procs[n].poll() is not None)

    def sigint(self, *names: str, timeout_s: float = 300.0) -> dict:
        """
        SIGINT ``names`` (all if none), wait for each; returns {name: exit code}.

        ``timeout_s`` is a deadline for a process that hangs, not a speed requirement: a
        healthy process shutting down on a loaded machine may be slow.
        """
        names = names or tuple(self.procs)
        for n in names:
            if self.procs[n].poll() is None:
                self.procs[n].send_signal(signal.SIGINT)
        out = {}
        for n in names:
            try:
                out[n] = self.procs[n].wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                out[n] = None
        return out

    def kill_all(self) -> None:
        for p in self.procs.values():
            if p.poll() is None:
                p.kill()
                p.wait(timeout=10)


class Listener:
    """A plain rclpy node in this process, as ``ros2 topic echo`` would be (default QoS)."""

    def __init__(self, name: str):
        from rclpy.executors import SingleThreadedExecutor
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=DOMAIN)
        self.node = rclpy.create_node(name, context=self.ctx)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)

    def subscribe(self, msg_type, topic: str, qos=10) -> list:
        got: list = []
        self.node.create_subscription(msg_type, topic, got.append, qos)
        return got

    def spin(self) -> None:
        self.ex.spin_once(timeout_sec=0.05)

    def until(self, condition, what: str, timeout_s: float = 300.0) -> None:
        def check():
            self.spin()
            return condition()
        wait_for(check, timeout_s=timeout_s, what=what)

    def close(self) -> None:
        self.ex.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.ctx)


@contextmanager
def started(log_dir: Path, listener_name: str):
    """Processes to start and a listener node; on the way out the listener closes and every
    process still running is killed."""
    procs = Procs(log_dir)
    listener = Listener(listener_name)
    try:
        yield procs, listener
    finally:
        listener.close()
        procs.kill_all()


def diag_values(msgs: list, node: str) -> list:
    """The key values of each /diagnostics status of ``node`` (e.g. "/nfodd/plant_sim")."""
    out = []
    for m in msgs:
        for st in m.status:
            if st.name == node:
                out.append({kv.key: kv.value for kv in st.values})
    return out


def assert_clean(procs: Procs, codes: dict) -> None:
    for name, rc in codes.items():
        text = procs.log(name)
        assert rc == 0, f"{name} exit code {rc}:\n{text[-3000:]}"
        assert "Traceback" not in text, text[-3000:]


def assert_finalised(bag_dir: Path, n_min: int):
    """The bag was closed by the recorder (not cut off) and rosbag2 tools can read it."""
    assert (bag_dir / "metadata.yaml").is_file()
    data = read_bag(bag_dir)
    assert not data.truncated
    lengths = {t: len(data.float64.get(t, ())) for t in T.PER_SAMPLE_TOPICS}
    assert min(lengths.values()) >= n_min, lengths
    try:
        from rosbags.rosbag2 import Reader
    except ImportError:
        return data
    with Reader(bag_dir) as r:
        counts = {c.topic: c.msgcount for c in r.connections}
    for t, n in lengths.items():
        assert counts[t] >= n, (t, counts[t], n)
    return data


# ------------------------------------------------------------------------------ 1
def test_hand_started_nodes_stream_to_any_subscriber(tmp_path):
    from std_msgs.msg import Float64
    graph = tuple(exe for _, exe in NODES)
    with started(tmp_path, "live_listener") as (procs, listener):
        for pkg, exe in NODES:
            procs.start(pkg, exe)  # no arguments at all
        early = listener.subscribe(Float64, T.LDV_FLYING_HEIGHT_NM)
        listener.until(lambda: len(early) >= 200 or procs.ended(),
                       what="200 flying-height samples from nodes started with no arguments")
        assert len(early) >= 200, procs.ended()
        assert all(math.isfinite(m.data) for m in early)
        # a subscriber that comes once the run is going gets the samples from then on
        late = listener.subscribe(Float64, T.PLANT_FLYING_HEIGHT_NM)
        listener.until(lambda: len(late) >= 200 or procs.ended(),
                       what="200 samples on a late subscription")
        assert not procs.ended(), procs.ended()
        # a late nfodd recorder joins the running graph and records from then on
        bag, status = tmp_path / "late-bag", tmp_path / "late-status.json"
        procs.start("nfodd_bringup", "recorder", "--ros-args", "-p", f"bag_dir:={bag}",
                    "-p", f"status_file:={status}")

        def recorded() -> int:  # the sample every topic has reached (0: not on every topic)
            st = read_status(status)
            counts = st.counts if st is not None else {}
            return min(counts.values()) if len(counts) == len(T.PER_SAMPLE_TOPICS) else 0

        listener.until(lambda: recorded() > 0 or procs.ended(),
                       what="the late recorder writing every per-sample topic")
        assert not procs.ended(), procs.ended()
        r0 = recorded()
        listener.until(lambda: recorded() >= r0 + 2000 or procs.ended(),
                       what="2000 more samples recorded by the late recorder")
        assert not procs.ended(), procs.ended()
        codes = procs.sigint("recorder")  # it closes its bag; the graph goes on
        n_before = len(late)
        listener.until(lambda: len(late) > n_before + 100 or procs.ended(*graph),
                       what="the graph going on")
        assert not procs.ended(*graph), procs.ended(*graph)
        codes.update(procs.sigint(*graph))
    assert_clean(procs, codes)
    log = procs.log("recorder")
    assert "joined a running graph" in log, log[-3000:]
    assert "bag closed" in log, log[-3000:]
    assert_late_bag(bag, tmp_path, n_min=2000)


def assert_late_bag(bag: Path, tmp_path: Path, n_min: int) -> None:
    """A late recording: finalised, each topic's samples the in-process run's, analysable."""
    assert (bag / "metadata.yaml").is_file()
    data = read_bag(bag)
    assert not data.truncated
    assert all("different lengths" in w for w in data.warnings), data.warnings
    signals, first, notes = analyse.place_samples(data)
    assert set(signals) == set(T.PER_SAMPLE_TOPICS), sorted(signals)
    assert min(first.values()) > 0, first  # it did start late
    assert not notes, notes  # on the sample grid, no hole
    assert min(len(v) for v in signals.values()) >= n_min
    end = max(first[t] + len(v) for t, v in signals.items())
    # the graph started by hand runs the defaults: the in-process run on them gives each sample
    ref = run_inprocess(Scenario(name="live", seed=1, duration_s=end * C.SAMPLE_PERIOD_S))
    for topic, v in signals.items():
        k0 = first[topic]
        assert np.array_equal(v, ref.signals[topic][k0:k0 + len(v)]), \
            f"{topic}: the late recording is not the run's samples {k0}.."
    jf = tmp_path / "late.json"
    out = subprocess.run([str(Path(__file__).resolve().parents[1] / "nfodd"), "analyse",
                          str(bag), "--scenario", "flying-height-1650", "--no-report",
                          "--json", str(jf)], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0 and "Traceback" not in out.stdout + out.stderr, out.stderr
    assert "the recording starts late" in out.stderr, out.stderr
    assert "not_computed" in jf.read_text()


# ------------------------------------------------------------------------------ 2
def test_composed_unbounded_paced_run_is_bit_exact_and_stops_on_sigint(tmp_path):
    from diagnostic_msgs.msg import DiagnosticArray
    bag = tmp_path / "bag"
    with started(tmp_path, "live_diag") as (procs, listener):
        diags = listener.subscribe(DiagnosticArray, T.DIAGNOSTICS)
        # no duration: unbounded; no real_time_factor: 1.0 (paced to the wall clock)
        p = procs.start("nfodd_bringup", "composed", "--ros-args", "-p", f"bag_dir:={bag}")

        def plant():
            return diag_values(diags, "/nfodd/plant_sim")

        def paced_samples() -> int:
            return max((int(v["samples"]) for v in plant()), default=0)

        listener.until(lambda: paced_samples() >= 12000 or p.poll() is not None,
                       what="1.2 s of simulated time in the plant's diagnostics")
        assert p.poll() is None, procs.log("composed")[-3000:]
        reports = [v for v in plant() if int(v["samples"]) > 0]
        assert reports and all(v["real_time_factor_target"] == "1" for v in reports), reports
        achieved = [float(v["real_time_factor_achieved"]) for v in reports]
        # pacing never runs faster than asked (deterministic: the grant follows the wall clock)
        assert all(0.0 < a <= 1.05 for a in achieved), achieved
        # a late nfodd recorder cannot place the composed process's samples (its topics leave
        # it only while an outside subscriber is matched): one line, exit 1, the graph goes on
        rec = procs.start("nfodd_bringup", "recorder", "--ros-args",
                          "-p", f"bag_dir:={tmp_path / 'late-bag'}")
        listener.until(lambda: rec.poll() is not None or p.poll() is not None,
                       what="the late recorder to refuse the composed process")
        text = procs.log("recorder")
        assert rec.returncode == 1 and "never announced" in text, text
        assert "Traceback" not in text, text
        assert p.poll() is None, procs.log("composed")[-3000:]
        codes = procs.sigint("composed")
    assert_clean(procs, codes)
    data = assert_finalised(bag, 10000)
    # pacing only delays: the samples are those of the in-process run on the same defaults
    n = min(len(data.float64[t]) for t in T.PER_SAMPLE_TOPICS)
    ref = run_inprocess(Scenario(name="live", seed=1, duration_s=n * C.SAMPLE_PERIOD_S))
    assert set(COLUMNS) == set(T.PER_SAMPLE_TOPICS)
    for topic in COLUMNS:
        got = data.float64[topic][:n]
        assert np.array_equal(got, ref.signals[topic]), \
            f"{topic}: the paced graph differs from in-process"


# ------------------------------------------------------------------------------ 3
def test_unbounded_process_graph_recorded_by_hand_stops_on_sigint(tmp_path):
    from std_msgs.msg import UInt64
    bag = tmp_path / "bag"
    with started(tmp_path, "live_progress") as (procs, listener):
        progress = listener.subscribe(UInt64, T.FLOW_CREDIT)
        procs.start("nfodd_bringup", "recorder", "--ros-args", "-p", f"bag_dir:={bag}")
        for pkg, exe in NODES:  # they wait for the recorder: the bag starts at sample 0
            procs.start(pkg, exe, "--ros-args", "-p", "require_recorder:=true")
        listener.until(lambda: (progress and progress[-1].data >= 2000) or any(
            p.poll() is not None for p in procs.procs.values()),
            what="2000 samples recorded")
        assert progress and progress[-1].data >= 2000, \
            {n: p.poll() for n, p in procs.procs.items()}
        codes = procs.sigint("recorder")  # the recorder first: it closes the bag
        codes.update(procs.sigint(*(exe for _, exe in NODES)))
    assert_clean(procs, codes)
    assert "bag closed" in procs.log("recorder")
    assert_finalised(bag, 2000)
