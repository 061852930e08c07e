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
``plant_sim``: the rig's plant (PlantSim) as a ROS 2 node.

Sample k is computed as soon as drive(k) arrived on /nfodd/pzt/drive (the n-th drive message is
the drive of sample n), the recorder's flow credit allows it (``require_recorder``: the plant
never runs more than ``flow_window_samples`` ahead of the samples the recorder wrote; without
it there is no flow control and a recorder's progress is ignored) and the pacing allows it.
Publishes the per-sample disk / slider / flying height / spindle index and the safety
supervisor's state code (std_msgs/Float64, one message per sample) and /clock every
``clock_period_samples`` samples. Stops after ``duration_s`` (0: runs until Ctrl-C).

Pacing (the plant is the graph's clock master, like a simulator's real-time update rate):
``real_time_factor`` 1.0 (the default) keeps simulated time from running ahead of the wall
clock: at wall time t after the first sample the plant may have computed at most
``real_time_factor x t / 100 us`` samples, granted on a steady timer every
:data:`PACE_PERIOD_S`; a graph that falls behind makes up at most :data:`PACE_MAX_LEAD_S` of
its lag (the grant never runs further ahead of the plant), a longer stall is not made up. 0
runs as fast as the graph can (the experiments: ``nfodd run`` and the launch file set it). Like
the flow window, pacing only decides *when* a sample is computed, never its value (bit-exact). The
achieved factor (simulated time over wall time since the first sample, on the pacing clock:
never above the target) is in /diagnostics (``real_time_factor_achieved``).

Drive watchdog (the graph's side of the supervisor's missing-drive input, docs/plant.md
section 9): once the graph runs (the gate open), a *lost* node is a fault:

- a node of the loop (:data:`LOOP_PEERS`: the sensors, the modeler, the controller) lost its
  liveliness, judged from its heartbeat on ``/nfodd/run`` by
  :meth:`~nfodd_ros.membership.RunMembership.judge`: silent for
  :data:`~nfodd_common.constants.SAMPLE_LIVELINESS_LEASE_S` and its process gone (killed) is
  lost at once; a stopped process after ``liveliness_grace_s``; a process that is only slow, on
  a loaded machine, is waited for (in the simulator no simulated time passes while the plant
  waits);
- the drive's publisher disappeared (its count drops to zero after it had matched: a clean
  exit);
- or, once :data:`WATCHDOG_ARM_SAMPLES` were processed, the plant waited for the drive of one
  sample longer than ``drive_timeout_s`` (wall clock; not while the flow window or the pacing
  holds it: a paced plant waits for its grant, not for the drive): the backstop for a process
  that is alive but hung.

After a fault the plant stops taking drives for good: every later drive is ignored (the retract
is latched), it steps with no drive (``PlantSim.step(None)``: the supervisor holds, then
retracts on its deterministic ramp), publishes until the head is parked plus
``FAULT_RUN_ON_SAMPLES``, waits (bounded) until the subscribers acknowledged those samples,
logs one ``fault:`` line with the cause and exits with :data:`FAULT_EXIT_CODE`. The wall
clock only decides at which sample the drive stops; what follows is the same for every run.
It cannot finish the scenario: the controller's topics stop, so the recorder's bag can never be
complete; exiting at once with the cause lets ``nfodd run`` fail fast with a bag that ends with
the head parked.

In a live session (``duration_s`` 0, no ``run_id``: nodes started by hand) the plant does not
exit: it steps until the head is parked (plus ``FAULT_RUN_ON_SAMPLES``, ending on a multiple of
the model copy period), then *holds* (publishes nothing, simulated time stands still) until
every node of the loop is back and joined (the lost one started again). Then it starts a new
epoch (``nfodd_ros.membership``): it announces the resume sample R, waits for every node's
acknowledgement, reloads the head (``Supervisor.reload_now``) and goes on from sample R. Each
step is one log line (``holding: ...``, ``resuming: ...``, ``epoch N: ...``).
"""

from __future__ import annotations

import dataclasses
import time

from rclpy.duration import Duration
from rosgraph_msgs.msg import Clock
from std_msgs.msg import UInt64

from nfodd_common import constants as C
from nfodd_common import topics as T
from nfodd_common.cdr import encode_float64
from nfodd_common.params import UNBOUNDED_SAMPLES, describe
from nfodd_ros.parameters import declare_params, read_params
from nfodd_ros.qos import CREDIT_QOS, SAMPLE_QOS_DEPTH
from nfodd_ros.runner import main_for
from nfodd_ros.sample_node import SampleNode
from nfodd_ros.watch import steady_timer

from .plant import PlantConfig, PlantSim, plant_config_from_mapping
from .supervisor import CONTACT, OK, PARKED

#: samples after which the drive watchdog is armed: the drive computed from the sample that
#: first used the modeler's first weight snapshot (tagged PERIOD - 1, used from PERIOD - 1 +
#: LATENCY) has arrived
WATCHDOG_ARM_SAMPLES = (C.MODEL_COPY_PERIOD_SAMPLES + C.MODEL_COPY_LATENCY_SAMPLES
                        + C.DRIVE_LATENCY_SAMPLES)
#: exit code of a run the drive watchdog ended (2 is a configuration error)
FAULT_EXIT_CODE = 3
#: samples published after the head reached its park drive (50 ms: the bag shows it stays)
FAULT_RUN_ON_SAMPLES = 500
#: most samples published after a drive fault, flow window or not (the queues hold 10 000)
FAULT_MAX_SAMPLES = SAMPLE_QOS_DEPTH // 4
#: longest wait (s, wall clock) for the subscribers to acknowledge the samples after a fault.
#: A dead or stopped subscriber (the node whose loss caused the fault) never acknowledges, so
#: this always runs out then; it must outlast a recorder slow on a loaded machine, because the
#: samples it has not received when the plant exits are gone (3 s lost 600 here under load)
FAULT_ACK_TIMEOUT_S = 15.0

#: the nodes of the loop the plant watches (every per-sample publisher but the plant)
LOOP_PEERS = tuple(sorted({who for _, who, _ in T.PER_SAMPLE_TOPICS.values()} - {"plant_sim"}))
#: a loop node silent this long (s) but alive is logged as late (once per episode)
LATE_LOG_S = 2.0 * C.SAMPLE_LIVELINESS_LEASE_S
#: the controller: its loss is the drive's (the wording the fault line has)
DRIVE_PEER = T.PER_SAMPLE_TOPICS[T.PZT_DRIVE][1]

#: period (s, wall clock) of the pacing timer: at real_time_factor 1 it grants 100 samples
PACE_PERIOD_S = 0.01
#: most wall time (s) the pacing grant runs ahead of the plant: a graph that fell behind
#: (a loaded machine) makes up at most this much of its lag (as fast as it can), then goes on
#: at the target rate. 0.05 s and 0.25 s measured alike on the loaded 2-core machine (-2 to -5 %
#: over 10 s at 1.0, benchmarks/bench_graph.py); the longer lead rides out short stalls
PACE_MAX_LEAD_S = 0.25

NODE_EXTRA_PARAMS = (
    {"name": "flow_window_samples", "default": 2000, "type": int, "lo": 1,
     "hi": SAMPLE_QOS_DEPTH // 2,
     "description": "the plant runs at most this many samples ahead of the recorder's progress",
     "read_only": True},
    {"name": "clock_period_samples", "default": 100, "type": int, "lo": 1, "hi": 100000,
     "description": "publish /clock every N samples", "read_only": True},
    {"name": "drive_timeout_s", "default": 30.0, "type": float, "lo": 0.01, "hi": 3600.0,
     "description": "drive watchdog backstop (wall clock): waiting this long for the drive of "
                    "one sample from a publisher that is still alive (hung) is a lost drive; "
                    "the supervisor holds, retracts and the run ends with a fault. A killed or "
                    "stopped controller is caught sooner, by its liveliness lease. Generous: a "
                    "loaded 2-core machine runs the graph at 0.01-0.1x real time and a healthy "
                    "process was seen silent for 2-30 s there; a real drive checks every "
                    "100 us sample (drive_hold_s)",
     "read_only": True},
    {"name": "real_time_factor", "default": 1.0, "type": float, "lo": 0.0, "hi": 100.0,
     "description": "pacing: simulated time runs at most this many times the wall clock "
                    "(1.0: real time, when the graph is fast enough); 0: as fast as possible "
                    "(the experiments: nfodd run and the launch file set 0). Only delays "
                    "samples, never changes them",
     "read_only": True},
)


def plant_param_entries() -> list[dict]:
    """Flat plant parameters (unique field names across the plant's config sections)."""
    sections = PlantConfig()
    out = []
    for f in dataclasses.fields(PlantConfig):
        out.extend(describe(type(getattr(sections, f.name))))
    return out


class PlantSimNode(SampleNode):
    """drive in; true disk, slider, flying height and spindle index out."""

    def __init__(self, **kw):
        super().__init__("plant_sim", inputs=(T.PZT_DRIVE,),
                         outputs=(T.PLANT_DISK_NM, T.PLANT_SLIDER_NM, T.PLANT_FLYING_HEIGHT_NM,
                                  T.SPINDLE_INDEX, T.PLANT_SUPERVISOR_STATE), **kw)
        names = declare_params(self, plant_param_entries())
        cfg = plant_config_from_mapping(read_params(self, names))
        extra = read_params(self, declare_params(self, NODE_EXTRA_PARAMS))
        self.plant = PlantSim(cfg, seed=self.seed + C.SEED_OFFSET_PLANT)
        self.window = int(extra["flow_window_samples"])
        self.clock_period = int(extra["clock_period_samples"])
        self.drive_timeout_s = float(extra["drive_timeout_s"])
        self.supervisor = self.plant.supervisor
        self._logged = 0  # supervisor transitions logged
        #: why the drive stopped (None: no drive fault) and the first sample without a drive
        self.fault_cause = None
        self.fault_sample = None
        self._fault_done = False
        self._wait_k = -1  # the sample the watchdog saw waiting for its drive, and since when
        self._wait_t = 0.0
        self._drive_pubs = 0  # most drive publishers matched so far, and their nodes
        self._drive_pub_names: list = []
        self._drive_queue = self.inputs[T.PZT_DRIVE]
        #: live session: the lost nodes the plant holds the head parked for (None: not
        #: holding), the epoch it resumes at (None: not resuming) and the rate-limited log
        self._held = None
        self._resume_epoch = None
        self._held_log = 0.0
        #: the loop's nodes whose heartbeat is late (logged once per episode)
        self._late: set = set()
        self._stall, self.stall = self.stall, self._stall_unless_held
        self._watchdog = steady_timer(self, min(0.05, self.drive_timeout_s / 10), self._watch)
        #: samples the recorder wrote (None: no recorder required, no flow control)
        self.credit = 0 if self.require_recorder else None
        #: pacing: target real-time factor (0: none), the samples granted so far (float) and
        #: the pacing clock's start and last tick (monotonic s; None before the first sample)
        self.rtf_target = float(extra["real_time_factor"])
        self._pace_granted = 0.0
        self._pace_t0 = None
        self._pace_t = 0.0
        self._pace_timer = None
        self._update_limit()
        self._clock_pub = self.create_publisher(Clock, T.CLOCK, 10)
        self._clock_msg = Clock()
        if self.require_recorder:
            self.create_subscription(UInt64, T.FLOW_CREDIT, self._on_credit, CREDIT_QOS)
        pacing = (f"paced at {self.rtf_target:g}x real time" if self.rtf_target > 0
                  else "not paced")
        flow = f"flow window {self.window}" if self.require_recorder else "no recorder required"
        run = ("until Ctrl-C" if self.n_total >= UNBOUNDED_SAMPLES
               else f"{self.n_total} samples")
        self.get_logger().info(f"plant_sim: {run}, {flow}, {pacing}, seed {self.seed}")

    # ------------------------------------------------------------------ flow and pacing
    def _update_limit(self) -> None:
        """Set :attr:`limit` (samples below it may be computed): run, flow window, pacing."""
        limit = self.n_total
        if self.credit is not None:
            limit = min(limit, self.credit + self.window)
        if self.rtf_target > 0:
            limit = min(limit, int(self._pace_granted))
        self.limit = limit

    def on_start(self) -> None:
        if self.rtf_target > 0:
            # the pacing clock starts with the first sample (and again at a resume): nothing
            # granted yet
            self._pace_t0 = self._pace_t = time.monotonic()
            self._pace_granted = float(self.k)
            self._update_limit()
            if self._pace_timer is None:
                self._pace_timer = steady_timer(self, PACE_PERIOD_S, self._pace)

    def _pace(self) -> None:
        """Pacing tick: grant the samples of the wall time since the last tick."""
        if self.fault_cause is not None or self.k >= self.n_total:
            return
        now = time.monotonic()
        rate = self.rtf_target / C.SAMPLE_PERIOD_S  # samples per wall-clock second
        granted = self._pace_granted + (now - self._pace_t) * rate
        self._pace_t = now
        # a bounded catch-up: the grant stays within PACE_MAX_LEAD_S of the plant
        self._pace_granted = min(granted, self.k + max(1.0, PACE_MAX_LEAD_S * rate))
        before = self.limit
        self._update_limit()
        if self.limit > before:
            self.process_ready()

    def achieved_rtf(self) -> float:
        """Return simulated over wall time since the first sample, on the pacing clock (or nan)."""
        if self._pace_t0 is None:
            return float("nan")
        wall = time.monotonic() - self._pace_t0
        return self.k * C.SAMPLE_PERIOD_S / wall if wall > 0 else float("nan")

    def step(self, drive_nm):
        # the outputs: disk, slider, flying height, spindle index, supervisor state
        s = self.plant.step(drive_nm)
        if self.k == 0 and self.membership is not None:
            # the true disk and slider of sample 0, where the LDV beams zeroed: a restarted
            # ldv_sensors zeroes on them (announced, see nfodd_ros.membership)
            self.membership.extra["ldv_zero_nm"] = [float(s[0]), float(s[1])]
        if len(self.supervisor.transitions) > self._logged:
            self._log_transitions()
        if (self.k + 1) % self.clock_period == 0:
            self._publish_clock(self.k + 1)
        return s[0], s[1], s[2], s[3], s[7]

    def _log_transitions(self) -> None:
        for tr in self.supervisor.transitions[self._logged:]:
            self.get_logger().warning(f"supervisor: {tr.from_state} -> {tr.to_state} at sample "
                                      f"{tr.sample} ({tr.t_s:.4f} s): {tr.reason}")
        self._logged = len(self.supervisor.transitions)

    # ------------------------------------------------------------------ drive watchdog
    def process_ready(self) -> None:
        if self.fault_cause is None:
            SampleNode.process_ready(self)
        elif self._resume_epoch is None:
            self._drive_queue.clear()  # latched: a late drive is ignored
        # resuming: the drives of the new epoch wait in the queue

    def on_input_lost(self, topic: str) -> None:
        """Hand a lost drive publisher to the safety supervisor (not the default stop)."""
        if topic != T.PZT_DRIVE:
            SampleNode.on_input_lost(self, topic)
        elif self.fault_cause is None and self.started and self.k < self.n_total:
            gone = ", ".join(self._drive_pub_names) or "unknown node"
            self._drive_fault(f"the publisher of {T.PZT_DRIVE} ({gone}) disappeared",
                              [DRIVE_PEER])

    def on_input_not_alive(self, topic: str) -> None:
        """Leave a drive publisher that lost its liveliness to the watchdog (:meth:`_watch`)."""
        if topic != T.PZT_DRIVE:
            SampleNode.on_input_not_alive(self, topic)

    def _lost_peers(self) -> dict:
        """{name: why} of the loop's nodes judged lost now (their heartbeats)."""
        m = self.membership
        if m is None:
            return {}
        m.judging()
        out = {}
        for name in LOOP_PEERS:
            why = m.judge(name)
            if why is not None:
                out[name] = why
                self._late.discard(name)
            elif m.silence(name) >= LATE_LOG_S:
                if name not in self._late:
                    self._late.add(name)
                    self.get_logger().warning(
                        f"{name} missed its liveliness lease (silent {m.silence(name):.1f} s) "
                        "but its process is there: waiting (late is not lost; stopped, it is "
                        f"lost after liveliness_grace_s {m.grace_s:g} s)")
            elif name in self._late:
                self._late.discard(name)
                self.get_logger().info(f"{name} is heard again")
        return out

    @staticmethod
    def _lost_line(lost: dict) -> str:
        parts = []
        for name, why in sorted(lost.items()):
            who = (f"the publisher of {T.PZT_DRIVE} ({name})" if name == DRIVE_PEER
                   else f"{name}")
            parts.append(f"{who} lost its liveliness ({why})")
        return "; ".join(parts)

    def _watch(self) -> None:
        """Watchdog tick (wall clock): a node lost, a drive publisher gone, a drive overdue."""
        if self._held is not None:
            self._watch_held()
            return
        if self.fault_cause is not None or not self.started or self.k >= self.n_total:
            return
        # a clean exit first: its publisher leaves the graph before its process ends
        n = self.count_publishers(T.PZT_DRIVE)
        if n > self._drive_pubs:
            self._drive_pubs = n
            self._drive_pub_names = sorted(
                i.node_name for i in self.get_publishers_info_by_topic(T.PZT_DRIVE))
        elif n == 0 and self._drive_pubs > 0:
            gone = ", ".join(self._drive_pub_names) or "unknown node"
            self._drive_fault(f"the publisher of {T.PZT_DRIVE} ({gone}) disappeared",
                              [DRIVE_PEER])
            return
        lost = self._lost_peers()
        if lost:
            self._drive_fault(self._lost_line(lost), sorted(lost))
            return
        if self.k < WATCHDOG_ARM_SAMPLES or self._drive_queue or self.k >= self.limit:
            self._wait_k = -1  # not waiting for a drive (not armed yet, or held by the flow)
            return
        now = time.monotonic()
        if self._wait_k != self.k:
            self._wait_k, self._wait_t = self.k, now
        elif now - self._wait_t >= self.drive_timeout_s:
            who = ", ".join(self._drive_pub_names) or "no publisher"
            self._drive_fault(f"no drive for sample {self.k} within {self.drive_timeout_s:g} s "
                              f"(publisher: {who})")

    def _drive_fault(self, cause: str, lost=()) -> None:
        """
        Stop taking drives; step without one until the head is parked.

        Then end the run (an experiment) or hold until ``lost`` are back (a live session).
        """
        self.fault_cause, self.fault_sample = cause, self.k
        self._drive_queue.clear()
        self.get_logger().warning(f"drive fault at sample {self.k} "
                                  f"({self.k * C.SAMPLE_PERIOD_S:.4f} s): {cause}; stepping "
                                  "without a drive (the supervisor holds, then retracts)")
        step, publish, sup = self.step, [p.publish for p in self.sample_pubs.values()], \
            self.supervisor
        end = min(self.n_total, self.k + FAULT_MAX_SAMPLES)
        k = self.k
        parked_at = None  # this fault's park (an earlier park, before a reload, does not count)
        period = C.MODEL_COPY_PERIOD_SAMPLES if self.live else 1
        while k < end or k % period:
            if parked_at is None and sup.state == PARKED:
                parked_at = k
            if parked_at is not None and k > parked_at + FAULT_RUN_ON_SAMPLES \
                    and k % period == 0:
                break
            for pub, v in zip(publish, step(None)):
                pub(encode_float64(v))
            k += 1
            self.k = k
        if self.live:
            self._hold(lost or self._drive_pub_names or [DRIVE_PEER])
        else:
            self._end_faulted()

    # ------------------------------------------------------------------ live session: hold
    def _hold(self, lost) -> None:
        """Hold the head parked (publish nothing) until ``lost`` are back (live session)."""
        m = self.membership
        self._held = sorted(lost)
        for name in self._held:
            m.forget(name)  # its next announcement is the restarted process
        m.extra["held"] = True
        m.announce(self.k, force=True)
        state = self.supervisor.state
        self.get_logger().warning(
            f"holding: head {state} at sample {self.k} ({self.k * C.SAMPLE_PERIOD_S:.4f} s); "
            f"waiting for {', '.join(self._held)} to come back (start it again with the same "
            "command)")

    def _missing_peers(self) -> list:
        """Return the loop's nodes not back yet: unheard, lost or not joined (subscribed)."""
        m = self.membership
        lost = self._lost_peers()
        return [n for n in LOOP_PEERS
                if n in lost or n not in m.peers or not m.peers[n]["joined"]]

    def _outputs_matched(self) -> bool:
        g = self.gate
        return all(g.pubs[t].get_subscription_count() >= len(g.expected[t]) for t in g.pubs)

    def _watch_held(self) -> None:
        """Resume once every node is back, then go on once every node acknowledged."""
        m = self.membership
        now = time.monotonic()
        missing = self._missing_peers()
        if not missing and not self._outputs_matched():
            missing = ["the subscriptions of " + ", ".join(self.gate.missing())]
        if self._resume_epoch is None:
            if missing:
                if now - self._held_log >= 10.0:
                    self._held_log = now
                    self.get_logger().info(f"holding the head parked at sample {self.k}: "
                                           f"waiting for {', '.join(missing)}")
                return
            self._resume_epoch = m.epoch + 1
            self._drive_queue.clear()  # the old epoch's drives (all here: the loop was idle)
            m.epoch = self._resume_epoch
            m.extra["resume_at"] = self.k
            m.announce(self.k, force=True)
            self.get_logger().info(
                f"resuming: {', '.join(self._held)} back; epoch {m.epoch} starts at sample "
                f"{self.k}, waiting for every node to acknowledge")
            return
        if missing:
            self._resume_epoch = None
            m.extra.pop("resume_at", None)
            m.announce(self.k, force=True)
            self.get_logger().warning(f"resume of epoch {m.epoch} called off: "
                                      f"{', '.join(missing)} lost again")
            return
        if any(m.peers[n]["epoch"] != m.epoch for n in LOOP_PEERS):
            return
        why = f"epoch {m.epoch}: {', '.join(self._held)} rejoined"
        reloaded = self.supervisor.reload_now(self.k, why)
        self.get_logger().info(
            f"{why}: every node acknowledged; " + (
                f"reloading the head from sample {self.k}" if reloaded else
                f"the supervisor is {self.supervisor.state}: the head stays parked"))
        self._held = None
        self._resume_epoch = None
        self.fault_cause = self.fault_sample = None
        m.extra.pop("resume_at", None)
        m.extra["held"] = False
        self._wait_k = -1
        self._drive_pubs = 0
        self.started = False  # on_start again: the pacing clock restarts at this sample
        self._update_limit()
        m.announce(self.k, force=True)
        self.process_ready()

    def _end_faulted(self) -> None:
        deadline = time.monotonic() + FAULT_ACK_TIMEOUT_S
        for pub in self.sample_pubs.values():
            left = deadline - time.monotonic()
            if left <= 0 or not pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9))):
                break
        st = self.supervisor.stats()
        parts = [f"fault: {self.fault_cause} at sample {self.fault_sample} "
                 f"({self.fault_sample * C.SAMPLE_PERIOD_S:.4f} s)"]
        # the latest retract and park: after a reload, the first ones were another episode
        trs = st["transitions"][::-1]
        retract = next((t for t in trs if t["to"] == "retracting"), None)
        park = next((t for t in trs if t["to"] == "parked"), None)
        if retract is not None:
            parts.append(f"supervisor retracted at {retract['t_s']:.4f} s ({retract['reason']})")
        if st["state"] == PARKED and park is not None:
            parts.append(f"head parked at {park['t_s']:.4f} s")
        elif st["state"] == CONTACT:
            parts.append("head touched the disk")
        elif st["state"] == OK:
            parts.append("supervisor still ok")
        parts.append(f"{self.k} samples published")
        self.get_logger().error("; ".join(parts))
        self._fault_done = True
        self.exit_code = FAULT_EXIT_CODE
        if not self.done.done():
            self.done.set_result(True)

    def _stall_unless_held(self, k, n_total, extra=()) -> None:
        if self._held is None:  # holding: said in its own lines
            self._stall(k, n_total, extra)

    def stall_extra(self):
        held = (self.inputs[T.PZT_DRIVE] and self.credit is not None
                and self.k >= self.credit + self.window)
        return [f"{T.FLOW_CREDIT} (recorded {self.credit})"] if held else []

    def state(self) -> str:
        if self._held is not None:
            return "holding the head parked: waiting for " + ", ".join(self._held)
        if self.fault_cause is not None:
            return "error"
        return super().state()

    def diag_values(self) -> dict:
        st = self.supervisor.stats()
        return {"credit": self.credit, "drive_backlog": len(self.inputs[T.PZT_DRIVE]),
                "real_time_factor_target": f"{self.rtf_target:g}",
                "real_time_factor_achieved": f"{self.achieved_rtf():.4f}",
                **self.plant.stats(),
                "supervisor_transitions": len(st["transitions"]),
                "supervisor_last_transition": (
                    f"{st['transitions'][-1]['to']} at {st['transitions'][-1]['t_s']:.4f} s: "
                    f"{st['transitions'][-1]['reason']}" if st["transitions"] else "none"),
                **{f"supervisor_{k}": st[k] for k in (
                    "range_limited_samples", "slew_limited_samples",
                    "takeoff_limited_samples", "drive_missing_samples",
                    "guard_dips", "contact_samples_armed", "retract_time_s",
                    "safe_state_time_s")},
                "drive_fault": self.fault_cause or "none"}

    def _on_credit(self, msg) -> None:
        if self.fault_cause is not None:
            return
        if msg.data > self.credit:
            self.credit = int(msg.data)
            self._update_limit()
            self.process_ready()

    def _publish_clock(self, k: int) -> None:
        ns = k * C.SAMPLE_PERIOD_NS
        self._clock_msg.clock.sec = ns // 1_000_000_000
        self._clock_msg.clock.nanosec = ns % 1_000_000_000
        self._clock_pub.publish(self._clock_msg)


def main(args=None) -> None:
    main_for(PlantSimNode, "plant_sim")


if __name__ == "__main__":
    main()
