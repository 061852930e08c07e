"""Shared rclpy plumbing of the nfodd nodes (the only nfodd_common module that imports rclpy).

* parameters: :func:`declare_params` declares a core's config fields (description, range,
  read-only) from :func:`nfodd_common.params.describe`-style dicts; :func:`read_params` reads
  them back; a :class:`~nfodd_common.params.ConfigError` becomes one log line and exit code 2.
* QoS: :data:`SAMPLE_QOS` (per-sample data), :data:`SETPOINT_QOS`, :data:`WEIGHTS_QOS`.
* :class:`StallWatch`: "waiting for sample k on ..." when a node's inputs run dry.
* :class:`SubscriberGate`: "do not publish before every expected subscriber matched", with a
  ~1 Hz "waiting for ..." log line.
* :class:`Diagnostics`: 1 Hz ``/diagnostics`` (node state, real-time factor, sample count, extras).
* :func:`run_nodes`: the standard ``main()`` (EventsExecutor; Ctrl-C -> exit 0, no traceback).
"""

from __future__ import annotations

import signal
import struct
import sys
import time
from collections import deque
from typing import Callable, Iterable, Optional, Sequence

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node as _RclpyNode
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message

from . import constants as C
from . import topics as T
from .params import ConfigError

# ------------------------------------------------------------------------------------ QoS
#: Per-sample Float64 topics: reliable (REP 2003: best-effort sensor-data subscribers still
#: match), deep enough to hold the flow-control window several times over.
SAMPLE_QOS_DEPTH = 10000
SAMPLE_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                        depth=SAMPLE_QOS_DEPTH, durability=DurabilityPolicy.VOLATILE)
#: Setpoint input topic (default QoS).
SETPOINT_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                          depth=10, durability=DurabilityPolicy.VOLATILE)
#: Weight snapshots (publishers): reliable, the last 100 kept for late joiners.
WEIGHTS_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                         depth=100, durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: Flow credit (recorder -> plant): only the latest matters.
CREDIT_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                        depth=10, durability=DurabilityPolicy.VOLATILE)

# ------------------------------------------------------------------- intra-process delivery
class IntraProcessBus:
    """rclcpp-style intra-process communication for rclpy (which has none): in the composed
    process, a message published on a graph topic reaches the subscribers in the same process
    by a function call instead of a DDS round trip, and goes out over DDS only while a
    subscriber outside the process is matched (so `ros2 topic echo` and external recorders
    still see every topic). Deliveries are queued and drained in FIFO order once the executor
    callback that published returns (every callback of these nodes is wrapped to count its
    depth), never inside the publishing node's code, so no node is re-entered while it is still
    in a loop of publishes. (rclpy's EventsExecutor has no guard conditions to post them with.)
    A drain gives the executor back every :attr:`TURN_S` and resumes as an executor task, so
    timers, services and the setpoint topic are served while the samples flow.
    """

    #: how often (s) a publisher re-reads its DDS subscription count (a late external
    #: subscriber, e.g. ``ros2 topic echo``, is served from then on)
    RECOUNT_PERIOD_S = 0.25
    #: longest stretch of deliveries (s) before the executor gets a turn
    TURN_S = 0.0005

    def __init__(self, topics: Iterable[str]):
        self.topics = set(topics)
        self.subs: dict = {t: [] for t in self.topics}
        self.publishers: list = []  # the _IntraProcessPublishers, re-counted by _drain
        self._queue: deque = deque()
        self._depth = 0
        #: set by :func:`run_nodes`: the executor the bus yields to between turns
        self.executor = None
        self._resume_pending = False
        self._next_recount = 0.0

    def subscribe(self, topic: str, msg_type, callback, raw: bool) -> None:
        self.subs[topic].append((callback, raw, msg_type))

    def guard(self, callback):
        """``callback`` wrapped so that deliveries it causes wait until it has returned."""
        def guarded(*args, **kwargs):
            self._depth += 1
            try:
                return callback(*args, **kwargs)
            finally:
                self._depth -= 1
                if self._depth == 0 and self._queue:
                    self._drain()
        return guarded

    def deliver(self, topic: str, data) -> None:
        q = self._queue
        for callback, raw, msg_type in self.subs[topic]:
            if raw != isinstance(data, (bytes, bytearray, memoryview)):
                payload = serialize_message(data) if raw else deserialize_message(bytes(data), msg_type)
            else:
                payload = data
            q.append((callback, payload))
        if self._depth == 0:
            self._drain()

    def _drain(self) -> None:
        q = self._queue
        now = time.monotonic()
        if now >= self._next_recount:
            self._next_recount = now + self.RECOUNT_PERIOD_S
            for pub in self.publishers:
                pub.recount()
        self._depth += 1
        try:
            # Hand the executor back after TURN_S, so timers, services, parameters and the
            # setpoint topic are served during a run (the data flow would otherwise never
            # return to it); the rest of the queue resumes as an executor task, FIFO kept.
            deadline = now + self.TURN_S if self.executor is not None else float("inf")
            n = 0
            while q:
                callback, payload = q.popleft()
                callback(payload)
                n += 1
                if n % 64 == 0 and time.monotonic() > deadline:
                    if q and not self._resume_pending:
                        self._resume_pending = True
                        self.executor.create_task(self._resume)
                    return
        finally:
            self._depth -= 1

    def _resume(self) -> None:
        self._resume_pending = False
        if self._depth == 0 and self._queue:
            self._drain()


class _IntraProcessPublisher:
    """A publisher that also delivers to same-process subscribers through the bus."""

    def __init__(self, pub, bus: IntraProcessBus, topic: str):
        self._pub = pub
        self._bus = bus
        self._topic = topic
        self._external = pub.get_subscription_count()
        bus.publishers.append(self)

    def recount(self) -> None:
        """Re-read the DDS subscription count (the bus calls it every RECOUNT_PERIOD_S)."""
        self._external = self._pub.get_subscription_count()

    def publish(self, msg) -> None:
        if self._external:
            self._pub.publish(msg)
        self._bus.deliver(self._topic, msg)

    def get_subscription_count(self) -> int:
        self.recount()
        return self._external + len(self._bus.subs[self._topic])

    def __getattr__(self, name):
        return getattr(self._pub, name)


_BUS: Optional[IntraProcessBus] = None


def enable_intra_process(topics: Iterable[str]) -> IntraProcessBus:
    """Route these topics through an in-process bus for every node built afterwards."""
    global _BUS
    _BUS = IntraProcessBus(topics)
    return _BUS


class Node(_RclpyNode):
    """rclpy Node whose graph topics use the intra-process bus when one is enabled."""

    def create_publisher(self, msg_type, topic, qos_profile, **kwargs):
        pub = super().create_publisher(msg_type, topic, qos_profile, **kwargs)
        if _BUS is not None and topic in _BUS.topics:
            return _IntraProcessPublisher(pub, _BUS, topic)
        return pub

    def create_subscription(self, msg_type, topic, callback, qos_profile, **kwargs):
        if _BUS is not None and topic in _BUS.topics:
            _BUS.subscribe(topic, msg_type, callback, bool(kwargs.get("raw", False)))
            return None
        if _BUS is not None:
            callback = _BUS.guard(callback)
        return super().create_subscription(msg_type, topic, callback, qos_profile, **kwargs)

    def create_timer(self, timer_period_sec, callback, *args, **kwargs):
        if _BUS is not None:
            callback = _BUS.guard(callback)
        return super().create_timer(timer_period_sec, callback, *args, **kwargs)

    def create_service(self, srv_type, srv_name, callback, *args, **kwargs):
        if _BUS is not None:
            callback = _BUS.guard(callback)
        return super().create_service(srv_type, srv_name, callback, *args, **kwargs)


#: CDR of a std_msgs/Float64: little-endian encapsulation header + the double.
_F64 = struct.Struct("<4sd")
_CDR_LE = b"\x00\x01\x00\x00"


def float64_cdr(value: float) -> bytes:
    """Serialized std_msgs/msg/Float64 (what ``Publisher.publish(bytes)`` sends as is)."""
    return _F64.pack(_CDR_LE, value)


def float64_from_cdr(data: bytes, _at=struct.Struct("<d").unpack_from) -> float:
    """The value of a serialized std_msgs/msg/Float64 (what a ``raw=True`` subscription gets)."""
    return _at(data, 4)[0]


# ------------------------------------------------------------------------------ parameters
_PTYPE = {bool: ParameterType.PARAMETER_BOOL, int: ParameterType.PARAMETER_INTEGER,
          float: ParameterType.PARAMETER_DOUBLE, str: ParameterType.PARAMETER_STRING}


def descriptor(d: dict) -> ParameterDescriptor:
    """ParameterDescriptor of one ``describe()`` entry (description, range, read_only)."""
    kind = d.get("type", type(d["default"]))
    pd = ParameterDescriptor(name=d["name"], type=_PTYPE.get(kind, ParameterType.PARAMETER_NOT_SET),
                             description=str(d.get("description", "")),
                             read_only=bool(d.get("read_only", False)))
    lo, hi = d.get("lo"), d.get("hi")
    if kind is float and lo is not None and hi is not None:
        pd.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi), step=0.0)]
    elif kind is int and lo is not None and hi is not None:
        pd.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=0)]
    return pd


def declare_params(node: Node, entries: Iterable[dict]) -> list[str]:
    """Declare each ``describe()`` entry as a parameter; returns the names.

    Overrides from ``--params-file`` are type- and range-checked by rclpy at declaration; a
    violation is turned into a :class:`ConfigError` (one clear line).
    """
    names = []
    for d in entries:
        try:
            node.declare_parameter(d["name"], d["default"], descriptor(d))
        except Exception as exc:  # InvalidParameterTypeException, InvalidParameterValueException
            raise ConfigError(f"{node.get_name()}: parameter '{d['name']}': {exc}") from None
        names.append(d["name"])
    return names


def read_params(node: Node, names: Iterable[str]) -> dict:
    return {n: node.get_parameter(n).value for n in names}


RUN_PARAMS = (
    {"name": "scenario", "default": "", "type": str, "description": "scenario name (from the params file)",
     "read_only": True},
    {"name": "seed", "default": 1, "type": int, "description": "run seed; each core adds its SEED_OFFSET_*",
     "lo": 0, "hi": 2**31 - 1, "read_only": True},
    {"name": "duration_s", "default": 10.0, "type": float, "description": "simulated duration (s)",
     "lo": 1e-4, "hi": 1e6, "read_only": True},
    {"name": "require_recorder", "default": True, "type": bool,
     "description": "wait for the recorder's subscriptions before publishing", "read_only": True},
)


def declare_run_params(node: Node) -> dict:
    """scenario, seed, duration_s, require_recorder; returns their values."""
    return read_params(node, declare_params(node, RUN_PARAMS))


class RateLimitedLog:
    """Log a line at most every ``period_s`` (wall clock)."""

    def __init__(self, node: Node, period_s: float = 1.0):
        self._node = node
        self._period = period_s
        self._last = 0.0

    def __call__(self, text: str) -> None:
        now = time.monotonic()
        if now - self._last >= self._period:
            self._last = now
            self._node.get_logger().info(text)


class SubscriberGate:
    """Holds a node's per-sample output until every expected subscriber matched.

    ``publishers``: {topic: Publisher}; the expected subscribers come from
    :data:`nfodd_common.topics.EXPECTED_SUBSCRIBERS` (minus the recorder if not required).
    Once open it stays open (a subscriber that leaves later does not stop the run).
    """

    def __init__(self, node: Node, publishers: dict, require_recorder: bool = True):
        self.node = node
        self.pubs = dict(publishers)
        self.expected = {t: T.expected_subscribers(t, require_recorder) for t in self.pubs}
        self.open = False
        self.log = RateLimitedLog(node)

    def check(self) -> bool:
        if self.open:
            return True
        for t, pub in self.pubs.items():
            if pub.get_subscription_count() < len(self.expected[t]):
                return False
        self.open = True
        self.node.get_logger().info("all subscribers matched: publishing")
        return True

    def missing(self) -> dict:
        out = {}
        for t, want in self.expected.items():
            if self.pubs[t].get_subscription_count() >= len(want):
                continue
            have = {i.node_name for i in self.node.get_subscriptions_info_by_topic(t)}
            out[t] = [n for n in want if n not in have] or list(want)
        return out

    def ready(self) -> bool:
        """:meth:`check`, and while closed log (at most once a second) who is still missing."""
        if self.check():
            return True
        self.log_waiting()
        return False

    def log_waiting(self) -> None:
        for t, names in self.missing().items():
            self.log(f"waiting for subscribers on {t}: {', '.join(names)}")


class WaitingLogger:
    """``waiting for X`` at most once a second (X computed lazily)."""

    def __init__(self, node: Node, period_s: float = 1.0):
        self._log = RateLimitedLog(node, period_s)

    def __call__(self, what: str) -> None:
        self._log(f"waiting for {what}")


class StallWatch:
    """Called from a node's periodic tick: when its sample count has not moved since the last
    tick, logs (at most once a second) which inputs the next sample is still waiting for."""

    def __init__(self, node: Node, inputs: dict):
        self.inputs = inputs  # topic -> the node's FIFO of that input
        self.waiting = WaitingLogger(node)
        self._last_k = -1

    def __call__(self, k: int, n_total: int, extra: Sequence[str] = ()) -> None:
        stalled = k == self._last_k
        self._last_k = k
        if stalled and k < n_total:
            missing = [t for t, q in self.inputs.items() if not q] + list(extra)
            if missing:
                self.waiting(f"sample {k} on {', '.join(missing)}")


def steady_timer(node: Node, period_s: float, callback: Callable[[], None]):
    """A wall-clock timer (ticks even while the simulated /clock stands still)."""
    return node.create_timer(period_s, callback, clock=Clock(clock_type=ClockType.STEADY_TIME))


# ------------------------------------------------------------------------------ diagnostics
class Diagnostics:
    """1 Hz diagnostic_msgs/DiagnosticArray on /diagnostics for one node.

    ``values()`` returns the node-specific key values (str -> anything); ``state()`` the node
    state text (e.g. "waiting", "running", "done"). The real-time factor is the simulated time
    of ``samples()`` over the wall time since the first sample; ``cpu_us_per_sample`` is the
    process's CPU time (all threads, user + system: DDS included) per sample since then.
    """

    def __init__(self, node: Node, samples: Callable[[], int], state: Callable[[], str],
                 values: Optional[Callable[[], dict]] = None, period_s: float = 1.0):
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
        self._types = (DiagnosticArray, DiagnosticStatus, KeyValue)
        self.node = node
        self._samples = samples
        self._state = state
        self._values = values
        self._pub = node.create_publisher(DiagnosticArray, T.DIAGNOSTICS, 10)
        self._t0: Optional[float] = None
        self._cpu0 = 0.0
        self._n0 = 0
        self.rtf = float("nan")
        self.cpu_us_per_sample = float("nan")
        self._timer = steady_timer(node, period_s, self.publish)
        self._start_watch = steady_timer(node, 0.05, self._mark_start)  # until the first sample

    def _mark_start(self) -> None:
        n = self._samples()
        if self._t0 is None and n > 0:
            self._t0, self._n0, self._cpu0 = time.monotonic(), n, time.process_time()
        if self._t0 is not None:
            self._start_watch.cancel()

    def update(self) -> int:
        """Brings ``rtf`` and ``cpu_us_per_sample`` up to date; returns the sample count."""
        self._mark_start()
        n = self._samples()
        now = time.monotonic()
        if self._t0 is not None and now > self._t0 and n > self._n0:
            self.rtf = (n - self._n0) * C.SAMPLE_PERIOD_S / (now - self._t0)
            self.cpu_us_per_sample = (time.process_time() - self._cpu0) * 1e6 / (n - self._n0)
        return n

    def publish(self) -> None:
        DiagnosticArray, DiagnosticStatus, KeyValue = self._types
        n = self.update()
        state = self._state()
        st = DiagnosticStatus(level=DiagnosticStatus.OK if state != "error" else DiagnosticStatus.ERROR,
                              name=f"{self.node.get_namespace().rstrip('/')}/{self.node.get_name()}",
                              hardware_id="nfodd", message=state)
        kv = {"state": state, "samples": n, "real_time_factor": f"{self.rtf:.3f}",
              "cpu_us_per_sample": f"{self.cpu_us_per_sample:.0f}"}
        if self._values is not None:
            kv.update(self._values())
        st.values = [KeyValue(key=str(k), value=str(v)) for k, v in kv.items()]
        msg = DiagnosticArray(status=[st])
        msg.header.stamp = self.node.get_clock().now().to_msg()
        self._pub.publish(msg)


# ------------------------------------------------------------------------------ main runner
class NodeExit(Exception):
    """Raised by node construction to exit with a code after a log line."""

    def __init__(self, code: int, message: str = ""):
        super().__init__(message)
        self.code = code


def _has_ros_args(argv: Sequence[str]) -> bool:
    return "--ros-args" in argv


def _log_cost(nodes: Sequence[Node], name: str) -> None:
    """One line at the end of a run: the process's CPU per sample (the benchmark reads it)."""
    d = next((n.diag for n in nodes if getattr(n, "diag", None) is not None), None)
    if d is None:
        return
    d.update()
    print(f"[{name}] cost: {d.cpu_us_per_sample:.0f} us CPU per sample (process, all threads), "
          f"real-time factor {d.rtf:.3f}", file=sys.stderr)


def run_nodes(factories: Sequence[Callable[[], Node]], args: Optional[list] = None,
              done: Optional[Callable[[list], bool]] = None, name: str = "nfodd") -> int:
    """The standard ``main()``: init, build the nodes, spin one EventsExecutor, shut down.

    Each factory builds one node (after ``rclpy.init``). A node may set ``node.exit_code``
    and complete ``node.done`` (an rclpy Future) to end the process; SIGINT/SIGTERM end it
    with exit 0. A ConfigError while building a node is one log line and exit code 2.
    Returns the exit code (``main`` callers pass it to ``sys.exit``).
    """
    from rclpy.experimental import EventsExecutor
    from rclpy.task import Future

    args = list(sys.argv if args is None else args)
    try:
        from rclpy.signals import SignalHandlerOptions
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as exc:  # noqa: BLE001  bad --ros-args
        print(f"[{name}] error: cannot initialise ROS: {exc}", file=sys.stderr)
        return 2
    stop = Future()
    code = {"rc": 0}

    def on_signal(signum, frame):  # noqa: ARG001
        if not stop.done():
            stop.set_result(signum)

    old_int = signal.signal(signal.SIGINT, on_signal)
    old_term = signal.signal(signal.SIGTERM, on_signal)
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
        if _BUS is not None:
            _BUS.executor = executor
        for n in nodes:
            executor.add_node(n)
            fut = getattr(n, "done", None)
            if fut is not None:
                fut.add_done_callback(lambda f: (stop.done() or stop.set_result("done")))
        # a SIGINT arriving inside the C++ spin only sets the flag; poll it with a short timeout
        while not stop.done():
            executor.spin_until_future_complete(stop, timeout_sec=0.2)
        _log_cost(nodes, name)
        for n in nodes:
            code["rc"] = max(code["rc"], int(getattr(n, "exit_code", 0) or 0))
            fin = getattr(n, "finish", None)
            if fin is not None:
                fin()
        return code["rc"]
    except (KeyboardInterrupt, ExternalShutdownException):
        for n in nodes:
            fin = getattr(n, "finish", None)
            if fin is not None:
                try:
                    fin()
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
    """``main`` of a single-node executable."""
    sys.exit(run_nodes([factory], name=name))
