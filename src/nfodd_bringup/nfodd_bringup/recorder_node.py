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
``recorder``: writes every per-sample topic of the graph into a rosbag2 MCAP bag.

Subscribes (raw, no deserialisation) to the per-sample Float64 topics, to the weight snapshots,
to the setpoint input, and to the event topics: the accepted setpoint, control_enabled and the
two divergence guards' actions (latched nfodd_interfaces Setpoint / ControlEnabled /
GuardEvent, logged at the sample they apply to); a message of sample k on a per-sample topic is
logged at k x 100 us, the setpoint input at the sample time recorded so far. A per-sample
message carries no sample index: its publisher's sequence number (the message info, 1 for the
first message a node publishes: sample 0) gives it, so a recording may start at any sample and a
lost message is a hole, not a shift; in the composed process (the intra-process bus, no DDS) the
n-th message is sample n. Publishes its progress (complete samples written, std_msgs/UInt64) on
/nfodd/flow/recorder_progress every ~100 samples: the plant's flow control. Once every
per-sample topic holds samples(duration_s) messages the bag is closed and the node exits 0; on
Ctrl-C the bag is closed too. ``duration_s`` 0 (a recording started by hand) records until
Ctrl-C (SIGINT): the bag is finalised then (summary, footer, metadata.yaml), its custom data
giving the duration recorded. The recorder keeps no per-sample history (the writer flushes a
chunk at a time), so an unbounded recording grows the bag on disk, not the process.

The bag starts at sample 0 on every topic only if the nodes wait for the recorder
(``require_recorder`` true: ``nfodd run`` and the launch file set it). A recorder started by hand
after the nodes (``require_recorder`` false, the live default, or a run in progress) joins the
running graph and records from then on: each topic from the first sample it gets (one log line),
the latched setpoint and control_enabled history and the weight snapshots kept for late joiners
included; ``nfodd analyse`` places such a bag by its log times and says what it could not compute.
A recording that started late publishes no flow credit (it is not the run's recorder). Started by
hand (no ``run_id``) it refuses, in one line and with exit code 1, publishers of the graph's topics
that never announced themselves (the composed process: its topics leave it only while a subscriber
outside is matched, so their sequence numbers are not its samples) and an RMW without publication
sequence numbers (the message info) when the run is past sample 0.

Parameters: bag_dir (required), scenario_path (the params file, for the bag's scenario
description), compression (zstd | lz4 | none), credit_period_samples, status_file (a JSON
status the launcher follows, see :mod:`nfodd_bringup.run_status`; none by default),
gap_timeout_s.

Run identity and alignment: the recorder joins the run like every node
(:class:`~nfodd_ros.membership.RunMembership`, before it subscribes; it refuses a run of
another run id) and records the run id. A per-sample topic that stops for
``gap_timeout_s`` while the run goes on without it, and whose publisher is dead or stopped (it
lost its liveliness, :data:`~nfodd_common.constants.SAMPLE_LIVELINESS_LEASE_S`, or disappeared:
a publisher that is only slow on a loaded machine is not a gap), is a *gap*
(:mod:`.sample_gaps` has the rule); messages beyond a
topic's expected count (samples(duration_s), plus the L initial drives on the drive topic) are
a *misalignment*. Each is logged (one line), listed in the status file's ``gaps`` and in the
bag's custom data (``sample_gaps``, a JSON list), so the analysis can refuse to line the topics up.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.serialization import serialize_message
from std_msgs.msg import Float64, UInt64

from nfodd_common import constants as C
from nfodd_common import topics as T
from nfodd_common.cdr import decode_float64
from nfodd_common.params import UNBOUNDED_SAMPLES, ConfigError, run_samples, samples_text
from nfodd_interfaces.msg import ControlEnabled, FilterWeights, GuardEvent, Setpoint
from nfodd_ros.diagnostics import Diagnostics
from nfodd_ros.membership import RunMembership
from nfodd_ros.node import Node, with_message_info
from nfodd_ros.parameters import declare_params, declare_run_params, read_params
from nfodd_ros.qos import (CREDIT_QOS, LATCHED_EVENT_QOS, SAMPLE_QOS, SETPOINT_QOS,
                           WEIGHTS_QOS)
from nfodd_ros.runner import main_for
from nfodd_ros.watch import RateLimitedLog, WaitingLogger, steady_timer

from . import bag as bagmod
from .recording import run_custom_data
from .run_status import RunStatus, write_status
from .sample_gaps import GapWatch
from .scenarios import Scenario, load_scenario

RECORDER_PARAMS = (
    {"name": "bag_dir", "default": "", "type": str,
     "description": "bag directory to create (must not hold files)",
     "read_only": True},
    {"name": "scenario_path", "default": "", "type": str,
     "description": "the scenario's params file (recorded in the bag's custom_data)",
     "read_only": True},
    {"name": "compression", "default": "zstd", "type": str,
     "description": "chunk compression: zstd, lz4 or none",
     "read_only": True},
    {"name": "credit_period_samples", "default": 100, "type": int, "lo": 1, "hi": 100000,
     "description": "publish the recording progress every N samples", "read_only": True},
    {"name": "status_file", "default": "", "type": str,
     "description": "JSON status file to keep up to date (run_status; empty: none)",
     "read_only": True},
    {"name": "gap_timeout_s", "default": 10.0, "type": float, "lo": 0.1, "hi": 3600.0,
     "description": "a per-sample topic still for this long (wall clock) while another goes "
                    "on, its publisher dead or stopped (liveliness lost or gone), is reported "
                    "as a sample gap", "read_only": True},
)
#: message class of each event topic's type (T.EVENT_TOPICS)
EVENT_CLASSES = {T.SETPOINT_TYPE: Setpoint, T.CONTROL_ENABLED_TYPE: ControlEnabled,
                 T.GUARD_EVENT_TYPE: GuardEvent}
#: custom_data keys of the run identity and the alignment report
KEY_RUN_ID = "run_id"
KEY_SAMPLE_GAPS = "sample_gaps"


def custom_data_for(scn: Scenario, wall_s=None, rtf=None, run_id: str = "",
                    gaps=()) -> dict:
    d = run_custom_data(scn, "graph", wall_s, rtf)
    d[KEY_RUN_ID] = run_id
    d[KEY_SAMPLE_GAPS] = json.dumps(list(gaps))
    return d


class RecorderNode(Node):
    """Every per-sample topic, the weight snapshots and the setpoint into one bag."""

    #: how often (s, wall clock) the status file is rewritten during a run (a write costs
    #: ~0.3 ms CPU and up to a few ms of wall time here; the launcher polls at 10 Hz and its
    #: stall timeout is 60 s; the progress log line it replaces came once a second too)
    STATUS_PERIOD_S = 1.0

    def __init__(self, **kw):
        super().__init__("recorder", namespace=T.NAMESPACE, **kw)
        run = declare_run_params(self)
        p = read_params(self, declare_params(self, RECORDER_PARAMS))
        if not p["bag_dir"]:
            raise ConfigError("recorder: parameter 'bag_dir' is required (-p bag_dir:=DIR)")
        if p["scenario_path"]:
            self.scenario = load_scenario(p["scenario_path"], seed=int(run["seed"]),
                                          duration_s=float(run["duration_s"]),
                                          unbounded_ok=True)
        else:
            self.scenario = Scenario(name=run["scenario"] or "unknown", seed=int(run["seed"]),
                                     duration_s=float(run["duration_s"]))
        self.n_total = run_samples(run["duration_s"])
        #: duration_s 0: record until Ctrl-C
        self.unbounded = self.n_total >= UNBOUNDED_SAMPLES
        self.topics = list(T.PER_SAMPLE_TOPICS)
        try:
            self.bag = bagmod.BagWriter(p["bag_dir"], custom_data=custom_data_for(self.scenario),
                                        compression=p["compression"])
        except bagmod.BagError as exc:
            raise ConfigError(f"recorder: {exc}") from None
        self.bag_dir = Path(p["bag_dir"])
        for t in self.topics:  # channels in the table's order
            self.bag.add_topic(t, T.FLOAT64_TYPE, "sensor_reliable")
        for t, typ in T.EVENT_TOPICS.items():  # setpoint, control_enabled, guard actions
            self.bag.add_topic(t, typ, "latched_history")
        self.status_file = Path(p["status_file"]) if p["status_file"] else None
        self._status_written = ("", -1, 0, -1)  # (state, recorded, gaps, messages) in the file
        self._status_t = 0.0
        self._finished = False
        #: why the bag could not be written (a BagError, e.g. the disk full), "" if it could
        self.error = ""
        #: per topic: the next sample expected (1 + the last sample written), and the first
        self.counts = [0] * len(self.topics)
        self.first: list = [None] * len(self.topics)
        #: the recording started past sample 0 on some topic (no flow credit then)
        self.late = False
        #: messages beyond a topic's expected count; (count, time) of each topic's last change
        self.extra = [0] * len(self.topics)
        #: messages written per per-sample topic (counts - first - received: samples lost)
        self.received = [0] * len(self.topics)
        self._allowed_extra = [C.DRIVE_LATENCY_SAMPLES if t == T.PZT_DRIVE else 0
                               for t in self.topics]
        # the gap rule (sample_gaps.GapWatch): a stop of L + one credit period is no gap
        self._gap_watch = GapWatch(self.topics, self.n_total, float(p["gap_timeout_s"]),
                                   C.DRIVE_LATENCY_SAMPLES + int(p["credit_period_samples"]),
                                   time.monotonic())
        #: per-sample subscriptions, and the topics whose publishers all lost liveliness
        self._subs: list = []
        self._not_alive: set = set()
        #: one line per gap or misalignment found
        self.gaps: list = []
        self._gapped: set = set()
        self.recorded = 0
        self._total = 0
        self._next_check = 0
        self._credit_period = int(p["credit_period_samples"])
        self._check_every = max(1, self._credit_period * len(self.topics) // 2)
        self._t_first = None
        self._t_end = None
        self._credit_pub = self.create_publisher(UInt64, T.FLOW_CREDIT, CREDIT_QOS)
        self._credit_msg = UInt64()
        self._last_credit = -1
        # one snapshot per weights topic at every sample s < n with (s + 1) % period == 0
        self._weights_expected = self.n_total // C.MODEL_COPY_PERIOD_SAMPLES
        self._weights_count = {T.MODEL_WEIGHTS: 0, T.CONTROLLER_WEIGHTS: 0}
        #: the last snapshot's sample index; the highest one seen on each weights topic
        self._weights_last = self._weights_expected * C.MODEL_COPY_PERIOD_SAMPLES - 1
        self._weights_top = {T.MODEL_WEIGHTS: -1, T.CONTROLLER_WEIGHTS: -1}
        self._subscribed = False
        self._next_unannounced_check = 0.0
        self._given_run_id = str(run["run_id"])
        self.membership = None
        if self.bus is None:
            self.membership = RunMembership(self, run["run_id"], self.topics, late_ok=True)
        else:
            self._subscribe()
        self._tick = steady_timer(self, 0.1, self._on_tick)
        self._progress_log = RateLimitedLog(self, 1.0)
        self.waiting = WaitingLogger(self)
        self.diag = Diagnostics(self, lambda: self.recorded, self.state,
                                lambda: {"bag": str(self.bag_dir), "messages": self._total})
        what = "until Ctrl-C" if self.unbounded else f"{self.n_total} samples"
        self.get_logger().info(f"recording {what} into {self.bag_dir}")
        self._write_status()

    @property
    def run_id(self) -> str:
        """Return the run this recording belongs to ("" if none was given or adopted)."""
        return self.membership.run_id if self.membership is not None else self._given_run_id

    def _subscribe(self) -> None:
        self._subscribed = True
        for i, t in enumerate(self.topics):
            cb = self._make_cb(i, t)
            if self.bus is None:  # DDS: the publisher's sequence number gives the sample
                cb = with_message_info(cb)
            self._subs.append(self.create_subscription(
                Float64, t, cb, SAMPLE_QOS, raw=True,
                event_callbacks=SubscriptionEventCallbacks(
                    liveliness=self._liveliness_callback(i))))
        for t in (T.MODEL_WEIGHTS, T.CONTROLLER_WEIGHTS):
            self.create_subscription(FilterWeights, t, lambda m, t=t: self._on_weights(t, m),
                                     WEIGHTS_QOS)
        self.create_subscription(Float64, T.FLYING_HEIGHT_SETPOINT, self._on_setpoint,
                                 SETPOINT_QOS)
        for t, typ in T.EVENT_TOPICS.items():
            self.create_subscription(EVENT_CLASSES[typ], t, lambda m, t=t: self._on_event(t, m),
                                     LATCHED_EVENT_QOS)

    def _join(self) -> bool:
        """Subscribe once the run is joined; refuse (one line, exit code 1) a run in progress."""
        if self._subscribed:
            return True
        verdict = self.membership.verdict()
        if verdict is None:
            return False
        if verdict:
            self._refuse(verdict)
            return False
        self._subscribe()
        return True

    def _refuse(self, line: str) -> None:
        self.get_logger().error(line)
        self.exit_code = 1
        if not self.done.done():
            self.done.set_result(False)

    def _check_unannounced(self) -> bool:
        """
        Refuse (every ~1 s) publishers of the topics that never announced themselves.

        A composed process matched after it started: its sequence numbers count only what it
        sent out since, not samples. The bag is closed, marked misaligned (the reader refuses
        to line it up), exit code 1. Only for a recorder started by hand: one the nfodd
        launcher started (its run_id given) records nodes the launcher started, every one of
        which announces itself, so a late announcement there is a loaded machine, not a fault.
        """
        now = time.monotonic()
        if self._given_run_id or now < self._next_unannounced_check:
            return False
        self._next_unannounced_check = now + 1.0
        names = self.membership.unannounced()
        if not names:
            return False
        line = RunMembership.unannounced_line(names)
        if self._total:
            self.gaps.append(f"sample misalignment: {line}")
        self._refuse(line)
        return True

    def _liveliness_callback(self, i: int):
        def on_liveliness(info) -> None:
            if info.alive_count == 0 and info.not_alive_count > 0:
                self._not_alive.add(i)
            else:
                self._not_alive.discard(i)
        return on_liveliness

    def _publisher_down(self, i: int) -> bool:
        """Whether topic i's publishers all lost liveliness or left (composed: never)."""
        sub = self._subs[i] if i < len(self._subs) else None
        if sub is None:  # the composed process's bus: no outside publisher to lose
            return False
        return i in self._not_alive or sub.get_publisher_count() == 0

    def _report_gap(self, line: str) -> None:
        self.gaps.append(line)
        self.get_logger().warning(line)

    def _check_gaps(self) -> None:
        """Report a topic still for gap_timeout_s while the run went on, its publisher down."""
        for line in self._gap_watch.check(self.counts, time.monotonic(), self._publisher_down):
            self._report_gap(line)

    def _check_extra(self) -> None:
        for i, x in enumerate(self.extra):
            if x > self._allowed_extra[i] and ("extra", i) not in self._gapped:
                self._gapped.add(("extra", i))
                self._report_gap(f"sample misalignment: {self.topics[i]} carried {x} "
                                 f"message(s) beyond sample {self.n_total - 1} (expected "
                                 f"{self._allowed_extra[i]}): its samples are shifted")

    def state(self) -> str:
        if self._t_end is not None:
            return "done"
        return "recording" if self._total else "waiting for data"

    def _make_cb(self, i: int, topic: str):
        """Return the callback of per-sample topic i: ``cb(data)`` (bus) or ``cb(data, info)``."""
        counts = self.counts
        write = self.bag.write_float64
        value = decode_float64
        n = self.n_total

        extra = self.extra
        received = self.received

        def cb(data, info=None) -> None:
            k = counts[i]
            if info is not None:
                seq = info.get("publication_sequence_number")
                if seq is None:
                    if self.membership is not None and self.membership.joined_at:
                        if not self.done.done():
                            self._refuse("refusing to record: this RMW gives no "
                                         "publication sequence numbers, so the samples of a "
                                         "run in progress cannot be known: start the "
                                         "recorder before the nodes")
                        return
                else:
                    k = int(seq) - 1
                    if k < counts[i]:
                        self._misplaced(i, k)
                        return
            if self.first[i] is None:
                self._first_sample(i, k)
            if k >= n:
                extra[i] += 1  # e.g. the drives of samples n .. n+L-1: not part of the run
                return
            counts[i] = k + 1
            try:
                write(topic, k, value(data))
            except bagmod.BagError as exc:
                self._bag_failed(exc)
                return
            received[i] += 1
            self._total += 1
            if self._total >= self._next_check:
                self._check()
        return cb

    def _first_sample(self, i: int, k: int) -> None:
        self.first[i] = k
        if k > 0 and not self.late:
            self.late = True
            self.get_logger().info(
                f"joined a running graph: {self.topics[i]} from sample {k} "
                f"(t = {k * C.SAMPLE_PERIOD_S:.4f} s); every topic is recorded from the first "
                "sample it gets (no flow credit: this is not the run's recorder)")

    def _start_sample(self) -> int:
        """Return the recording's first sample (0 unless it joined late; the earliest topic's)."""
        firsts = [f for f in self.first if f is not None]
        return min(firsts) if self.late and firsts else 0

    def _misplaced(self, i: int, k: int) -> None:
        """Report a sample that came again or out of order (two publishers on one topic)."""
        if ("again", i) not in self._gapped:
            self._gapped.add(("again", i))
            self._report_gap(f"sample misalignment: {self.topics[i]} carried sample {k} after "
                             f"sample {self.counts[i] - 1} (two publishers on one topic?)")

    def _on_weights(self, topic: str, msg) -> None:
        if self._t_end is None and not self.error:
            try:
                self.bag.write_filter_weights(topic, int(msg.sample_index), msg.weights)
            except bagmod.BagError as exc:
                self._bag_failed(exc)
                return
            self._weights_count[topic] += 1
            self._weights_top[topic] = max(self._weights_top[topic], int(msg.sample_index))
            if self.recorded >= self.n_total:
                self._check()  # the per-sample topics are complete: this may be the last message

    def _on_setpoint(self, msg) -> None:
        if self._t_end is None and not self.error:
            try:
                self.bag.write_float64(T.FLYING_HEIGHT_SETPOINT, self.recorded, float(msg.data))
            except bagmod.BagError as exc:
                self._bag_failed(exc)

    def _bag_failed(self, exc: Exception) -> None:
        """
        Stop recording: the bag cannot be written (e.g. the disk is full); say so once.

        The writer has cut the file back to its last complete chunk and written metadata.yaml;
        the error (path and bytes written) goes to the log and the status file, exit code 1.
        """
        if self.error:
            return
        self.error = " ".join(str(exc).split())
        self.recorded = min(self.counts)
        self.get_logger().error(f"recording stopped: {self.error}")
        self.exit_code = 1
        self.finish()
        if not self.done.done():
            self.done.set_result(True)

    def _on_event(self, topic: str, msg) -> None:
        """Write an event (setpoint, control_enabled, guard action) at the sample of it."""
        k = int(msg.sample_index)
        if self._t_end is None and k < self.n_total:
            self.bag.write_cdr(topic, k * C.SAMPLE_PERIOD_NS, serialize_message(msg))

    def _check(self) -> None:
        if self._t_first is None:
            self._t_first = time.monotonic()
        self._next_check = self._total + self._check_every
        rec = min(self.counts)
        self.recorded = rec
        if not self.late and (rec - self._last_credit >= self._credit_period
                              or rec >= self.n_total):
            self._last_credit = rec
            self._credit_msg.data = rec
            self._credit_pub.publish(self._credit_msg)
        # Weight snapshots travel on their own topics and may arrive after the last sample.
        # (a late recording got the latched ones kept for late joiners, not all: the last
        # snapshot's sample index says it is complete)
        last = self._weights_last
        weights_done = all(c >= self._weights_expected or self._weights_top[t] >= last
                           for t, c in self._weights_count.items())
        if rec >= self.n_total and weights_done and self._t_end is None:
            self._t_end = time.monotonic()
            self.finish()
            if not self.done.done():
                self.done.set_result(True)

    def _on_tick(self) -> None:
        if self._t_end is not None or self.done.done() or not self._join():
            return
        if self.membership is not None:
            self.membership.announce(self.recorded)
            if self._check_unannounced():
                return
        if self._total:
            self._check()
            self._check_gaps()
            self._check_extra()
        if self._t_end is None:
            if self._total == 0:
                self.waiting(f"samples on {len(self.topics)} per-sample topics")
            self._progress_log(f"recorded {self.recorded}/{samples_text(self.n_total)} "
                               "samples")
            self._write_status()

    def _write_status(self, wall_s=None, rtf=None) -> None:
        """
        Keep the status file (if any) up to date.

        Rewritten at once when the state changes, at most every STATUS_PERIOD_S for progress.
        """
        if self.status_file is None:
            return
        if self._finished:
            state = "done" if self._t_end is not None else "closed"
        else:
            state = "recording" if self._total else "waiting"
        now = time.monotonic()
        last_state, last_recorded, last_gaps, last_messages = self._status_written
        messages = sum(self.counts)  # moves on while a dead node's topic holds `recorded` back
        progressed = ((self.recorded != last_recorded or messages != last_messages)
                      and now - self._status_t >= self.STATUS_PERIOD_S)
        if not (self._finished or state != last_state or progressed
                or len(self.gaps) != last_gaps):
            return
        # total 0: unbounded (the launcher never runs one)
        status = RunStatus(state=state, recorded=self.recorded,
                           total=0 if self.unbounded else self.n_total,
                           wall_s=wall_s, real_time_factor=rtf, run_id=self.run_id,
                           gaps=tuple(self.gaps), error=self.error,
                           counts=dict(zip(self.topics, self.counts)))
        try:
            write_status(self.status_file, status)
            self._status_written = (state, self.recorded, len(self.gaps), messages)
            self._status_t = now
        except OSError as exc:
            self.get_logger().warning(f"status file {self.status_file}: {exc}")

    def finish(self) -> None:
        """Close the bag (idempotent): at the end of the run and on Ctrl-C."""
        if self._finished:
            return
        self._finished = True
        end = self._t_end or time.monotonic()
        wall = (end - self._t_first) if self._t_first is not None else 0.0
        start = self._start_sample()
        rtf = (self.recorded - start) * C.SAMPLE_PERIOD_S / wall if wall > 0 else None
        if self._total:
            self._check_extra()
        scn = self.scenario
        if self.unbounded:  # the bag says how long it is
            scn = dataclasses.replace(scn, duration_s=self.recorded * C.SAMPLE_PERIOD_S)
        try:
            self.bag.update_custom_data(custom_data_for(scn, wall, rtf, self.run_id,
                                                        self.gaps))
        except Exception as exc:  # noqa: BLE001
            self.get_logger().warning(f"custom data: {exc}")
        try:
            self.bag.close()
        except bagmod.BagError as exc:  # the disk filled while closing: cut, one line
            if not self.error:
                self.error = " ".join(str(exc).split())
                self.get_logger().error(f"recording stopped: {self.error}")
                self.exit_code = 1
        self._write_status(wall, rtf)
        for line in self.lost_lines():
            self.get_logger().warning(line)
        what = (f"samples {start}-{max(start, self.recorded - 1)} (joined late)" if self.late
                else f"{self.recorded}/{samples_text(self.n_total)} samples")
        self.get_logger().info(f"recorded {what}; "
                               f"bag closed: {self.bag_dir} (wall {wall:.2f} s, "
                               f"real-time factor {rtf if rtf is not None else float('nan'):.3f})")

    def lost_lines(self) -> list:
        """One line per per-sample topic that lost samples between its first and last one."""
        lines = []
        for i, topic in enumerate(self.topics):
            if self.first[i] is None:
                continue
            span = self.counts[i] - self.first[i]
            lost = span - self.received[i]
            if lost > 0:
                lines.append(f"{topic} lost {lost} of {span} samples ({self.first[i]}-"
                             f"{self.counts[i] - 1}): holes in the bag")
        return lines


def main(args=None) -> None:
    main_for(RecorderNode, "recorder")


if __name__ == "__main__":
    main()
