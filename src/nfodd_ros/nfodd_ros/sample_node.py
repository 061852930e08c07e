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
The skeleton of a per-sample node: sample k is processed once every input of sample k is here.

A per-sample node names its input and output topics (``std_msgs/Float64``, one message per
sample; the n-th message on a topic is sample n) and implements :meth:`SampleNode.step`: the
inputs of one sample in, its outputs out (the core's ``step``, plus what the node publishes
besides). :class:`SampleNode` holds the rest: one FIFO per input, the subscriber gate (nothing
is published before every expected subscriber matched), the loop over complete samples, the
0.25 s tick (gate log, stall log), the node's state and its diagnostics.

Live by default: a node started by hand (no parameters) publishes as soon as its peers
subscribed, whether or not a recorder does (``require_recorder`` false; ``nfodd run`` and the
launch file set it true: no sample lost from sample 0), and runs until Ctrl-C (``duration_s``
0). It keeps no per-sample history: the input FIFOs hold what the loop has not consumed yet
(bounded by the pipeline: the drive latency, the flow window, the model snapshot period).

Run identity and lost peers (separate processes; the composed process has no outside peers):
the node first joins the run (:class:`~nfodd_ros.membership.RunMembership`: in an experiment it
refuses, in one line and with exit code 1, a graph that is past sample 0 or runs another
``run_id``) and only then subscribes to its inputs; an input whose publisher count drops to
zero after it had matched calls :meth:`SampleNode.on_input_lost` (default: one line, then, in
an experiment, exit code 1 after ``input_lost_grace_s``). The inputs ask for the publishers'
liveliness lease (:data:`~nfodd_ros.qos.SAMPLE_QOS`): an input whose every publisher missed
its lease calls :meth:`SampleNode.on_input_not_alive` (default: one warning line; back alive,
one info line); whether the peer is lost is judged by
:meth:`~nfodd_ros.membership.RunMembership.judge` (the plant's).

Live session (``duration_s`` 0 and no ``run_id``: nodes started by hand): a lost input is
waited for, never an exit. A node started again while the session is past sample 0 rejoins
(it subscribes and processes nothing); when the plant announces a new epoch with its resume
sample R, every node drops its input queues, continues at sample R (:meth:`on_resume`, then
:meth:`on_start` again once its subscribers matched) and announces the epoch.
"""

from __future__ import annotations

import time
from collections import deque
from typing import Optional, Sequence

from rclpy.event_handler import SubscriptionEventCallbacks
from std_msgs.msg import Float64

from nfodd_common import topics as T
from nfodd_common.cdr import decode_float64, encode_float64
from nfodd_common.params import UNBOUNDED_SAMPLES, run_samples

from .diagnostics import Diagnostics
from .membership import EPOCH_OWNER, RunMembership
from .node import Node
from .parameters import declare_run_params
from .qos import SAMPLE_QOS
from .watch import StallWatch, SubscriberGate, steady_timer

_popleft = deque.popleft


class SampleNode(Node):
    """
    A node of the per-sample dataflow (namespace /nfodd, run parameters declared).

    ``inputs``: the per-sample topics :meth:`step` takes, in its argument order; ``outputs``:
    the per-sample topics it publishes, in the order of :meth:`step`'s result (values beyond
    the last output are not published). Hooks a node may override: :meth:`on_start`,
    :meth:`stall_extra`, :meth:`diag_values`, :meth:`on_input_lost`; a node that holds
    samples back (flow window, model snapshots) sets :attr:`limit` and calls
    :meth:`process_ready` when it rises (an attribute, not a method: the composed process
    reads it once per sample). A node that
    publishes more than Float64 outputs adds those publishers to :attr:`gate` (``gate.add``).
    """

    #: period (s, wall clock) of the tick that opens the gate and logs stalls
    TICK_S = 0.25

    def __init__(self, node_name: str, inputs: Sequence[str], outputs: Sequence[str], **kwargs):
        super().__init__(node_name, namespace=T.NAMESPACE, **kwargs)
        run = declare_run_params(self)
        self.seed = int(run["seed"])
        #: samples of the run (UNBOUNDED_SAMPLES for duration_s 0: until Ctrl-C)
        self.n_total = run_samples(run["duration_s"])
        self.require_recorder = bool(run["require_recorder"])
        self.input_lost_grace_s = float(run["input_lost_grace_s"])
        #: samples processed (and published) so far; during :meth:`step`, the sample's index
        self.k = 0
        #: samples below this index may be processed now (default: the whole run)
        self.limit = self.n_total
        #: the gate opened and :meth:`on_start` ran
        self.started = False
        #: {topic: FIFO of the values received and not yet processed}
        self.inputs = {t: deque() for t in inputs}
        self._queues = list(self.inputs.values())
        #: {topic: Publisher} of the outputs
        self.sample_pubs = {t: self.create_publisher(Float64, t, SAMPLE_QOS) for t in outputs}
        self._publish = [p.publish for p in self.sample_pubs.values()]
        self.gate = SubscriberGate(self, self.sample_pubs, self.require_recorder)
        self._loop = self._make_loop()
        #: {topic: Subscription} of the inputs (None on the composed process's bus)
        self.input_subs: dict = {}
        #: inputs whose publisher was matched once; inputs reported lost
        self._matched: set = set()
        self.lost_inputs: list = []
        #: inputs whose publishers all lost their liveliness (set by the event callbacks),
        #: and those already handed to :meth:`on_input_not_alive`
        self.inputs_not_alive: set = set()
        self._not_alive_seen: set = set()
        self._stop_at: Optional[float] = None
        #: a live session (runs until Ctrl-C, no run_id: started by hand): a lost peer is
        #: waited for and may rejoin; an experiment fails fast
        self.live = self.n_total >= UNBOUNDED_SAMPLES and not run["run_id"]
        #: True from a rejoin until the plant's next epoch: nothing is processed
        self.awaiting_resume = False
        #: the run this node belongs to (None in the composed process: joined at once)
        self.membership = None
        if self.bus is None:
            self.membership = RunMembership(self, run["run_id"], inputs,
                                            waits_for_recorder=self.require_recorder,
                                            rejoin_ok=self.live,
                                            grace_s=float(run["liveliness_grace_s"]))
            self.membership.on_resume = self._resume
        else:
            self._subscribe_inputs()
        self.stall = StallWatch(self, self.inputs)
        self._tick = steady_timer(self, self.TICK_S, self._on_tick)
        self.diag = Diagnostics(self, lambda: self.k, self.state, self.diag_values)

    # ------------------------------------------------------------------ what a node implements
    def step(self, *values: float) -> Sequence[float]:
        """Process sample :attr:`k`: its input values in, its output values out."""
        raise NotImplementedError

    def on_start(self) -> None:
        """Run once, when the gate opens, before the first sample."""

    def stall_extra(self) -> Sequence[str]:
        """Name what else the next sample waits for (for the stall log line)."""
        return ()

    def diag_values(self) -> dict:
        """Return the node-specific /diagnostics key values."""
        return {}

    def on_input_lost(self, topic: str) -> None:
        """
        React to ``topic`` losing its publisher (its count dropped to zero after a match).

        Default: one warning line naming the topic and its publishing node, then the node
        stops with exit code 1 after ``input_lost_grace_s`` (wall clock). The plant
        overrides this to hand over to its safety supervisor.
        """
        who = T.PER_SAMPLE_TOPICS.get(topic, ("", "its publisher"))[1]
        if self.live:
            self.get_logger().warning(
                f"input {topic} lost its publisher ({who}) at sample {self.k}: waiting for "
                "it to come back (live session)")
            return
        self.get_logger().warning(
            f"input {topic} lost its publisher ({who}) at sample {self.k}: stopping in "
            f"{self.input_lost_grace_s:g} s")
        if self._stop_at is None:
            self._stop_at = time.monotonic() + self.input_lost_grace_s

    def on_input_not_alive(self, topic: str) -> None:
        """
        React to every publisher of ``topic`` losing its liveliness (killed or stopped).

        Default: one warning line; the node goes on waiting (the plant overrides this to hand
        over to its safety supervisor).
        """
        who = T.PER_SAMPLE_TOPICS.get(topic, ("", "its publisher"))[1]
        self.get_logger().warning(
            f"input {topic}: its publisher ({who}) missed its liveliness lease at sample "
            f"{self.k} (late, stopped or killed): waiting")

    def on_resume(self, sample: int) -> None:
        """
        Set what the node keeps by sample index for a resume at ``sample``.

        Its input queues are empty, :attr:`k` is ``sample``; :meth:`on_start` follows once the
        subscribers matched.
        """

    # ------------------------------------------------------------------ the skeleton
    def state(self) -> str:
        """Return the node state for /diagnostics."""
        if not self.input_subs:
            return "joining the run"
        if not self.gate.open:
            return "waiting for subscribers"
        return "done" if self.k >= self.n_total else "running"

    def process_ready(self) -> None:
        """
        Process every sample whose inputs are all here (and below :attr:`limit`).

        Nothing a sample publishes reaches this node before the loop ends (DDS delivers in a
        later executor callback, the intra-process bus after this callback returns), so the
        limit is read once. This is the graph's hot path: in the composed process it runs once
        per sample, so its fixed cost counts as much as the loop's.
        """
        if not self.started:
            # not before the node joined the run (a snapshot or a credit may come first),
            # nor while it waits for the epoch it rejoins at
            if self.awaiting_resume or not self.input_subs or not self.gate.check():
                return
            self.started = True
            self.on_start()
        if self.k < self.limit:
            self._loop(self.k, self.limit)

    def _make_loop(self):
        """
        Build the loop of :meth:`process_ready`, written out for 1, 2 and 3 inputs.

        In the composed process it runs once per sample and node, so it is spelled like the
        per-node loops it replaces (``while q0 and q1 ...``), without a generic ``all()`` /
        ``map()`` per sample; more inputs take the generic loop.
        """
        queues = self._queues
        step, publish, encode = self.step, self._publish, encode_float64

        if len(queues) == 1:
            (q0,) = queues
            pop0 = q0.popleft

            def loop(k: int, limit: int) -> None:
                while q0 and k < limit:
                    for pub, v in zip(publish, step(pop0())):
                        pub(encode(v))
                    k += 1
                    self.k = k
        elif len(queues) == 2:
            q0, q1 = queues
            pop0, pop1 = q0.popleft, q1.popleft

            def loop(k: int, limit: int) -> None:
                while q0 and q1 and k < limit:
                    for pub, v in zip(publish, step(pop0(), pop1())):
                        pub(encode(v))
                    k += 1
                    self.k = k
        elif len(queues) == 3:
            q0, q1, q2 = queues
            pop0, pop1, pop2 = q0.popleft, q1.popleft, q2.popleft

            def loop(k: int, limit: int) -> None:
                while q0 and q1 and q2 and k < limit:
                    for pub, v in zip(publish, step(pop0(), pop1(), pop2())):
                        pub(encode(v))
                    k += 1
                    self.k = k
        else:
            def loop(k: int, limit: int) -> None:
                while all(queues) and k < limit:
                    for pub, v in zip(publish, step(*map(_popleft, queues))):
                        pub(encode(v))
                    k += 1
                    self.k = k
        return loop

    def _subscribe_inputs(self) -> None:
        for topic, q in self.inputs.items():
            self.input_subs[topic] = self.create_subscription(
                Float64, topic, self._input_callback(q), SAMPLE_QOS, raw=True,
                event_callbacks=SubscriptionEventCallbacks(
                    liveliness=self._liveliness_callback(topic)))

    def _liveliness_callback(self, topic: str):
        def on_liveliness(info) -> None:
            if info.alive_count == 0 and info.not_alive_count > 0:
                self.inputs_not_alive.add(topic)
            else:
                self.inputs_not_alive.discard(topic)
        return on_liveliness

    def _join(self) -> bool:
        """Whether the node joined the run (subscribed to its inputs); refuse in one line."""
        m = self.membership
        if m is None or self.input_subs:
            return True
        verdict = m.verdict()
        if verdict is None:
            return False
        if verdict:
            self.get_logger().error(verdict)
            self.exit_code = 1
            if not self.done.done():
                self.done.set_result(False)
            self.membership = None
            return False
        self._subscribe_inputs()
        if m.rejoining:
            self.awaiting_resume = True
            at = max((p["sample"] for p in m.peers.values()), default=0)
            self.get_logger().info(
                f"rejoining the live session (its nodes are at sample {at}): waiting for "
                f"{EPOCH_OWNER} to resume it")
        return True

    def inputs_matched(self) -> bool:
        """Whether every input subscription has matched a publisher."""
        return all(sub is not None and sub.get_publisher_count() > 0
                   for sub in self.input_subs.values())

    def _resume(self, sample: int, epoch: int) -> None:
        """Continue at ``sample`` in ``epoch`` (the plant's announcement); see the module doc."""
        m = self.membership
        if m is None or not self.input_subs or not self.inputs_matched():
            return  # not joined yet: the tick tries again
        for q in self._queues:
            q.clear()
        dropped = self.k
        self.k = int(sample)
        self.limit = self.n_total
        self.started = False
        self.gate.open = False  # check the subscribers again (a restarted peer's)
        self.awaiting_resume = False
        m.rejoining = False
        m.epoch = int(epoch)
        self.lost_inputs.clear()
        self._stop_at = None
        self.on_resume(self.k)
        self.get_logger().info(f"epoch {epoch}: resuming at sample {self.k} (was at {dropped}; "
                               "input queues dropped)")
        m.announce(self.k, force=True)
        self.process_ready()

    def _watch_inputs(self) -> None:
        """Call :meth:`on_input_lost` once for each input whose publishers all left."""
        for topic, sub in self.input_subs.items():
            if sub is None:
                continue
            if topic in self.lost_inputs:
                if not self.live or sub.get_publisher_count() == 0:
                    continue
                self.lost_inputs.remove(topic)  # a live session: its publisher is back
                self.get_logger().info(f"input {topic}: a publisher is back")
            if sub.get_publisher_count() > 0:
                self._matched.add(topic)
            elif topic in self._matched and self.k < self.n_total:
                self.lost_inputs.append(topic)
                self.on_input_lost(topic)
                continue
            if topic in self.inputs_not_alive:
                if topic not in self._not_alive_seen and self.k < self.n_total:
                    self._not_alive_seen.add(topic)
                    self.on_input_not_alive(topic)
            elif topic in self._not_alive_seen:
                self._not_alive_seen.discard(topic)
                self.get_logger().info(f"input {topic}: its publisher is alive again")
        if self._stop_at is not None and time.monotonic() >= self._stop_at:
            self._stop_at = None
            self.get_logger().error(f"stopping: lost {', '.join(self.lost_inputs)}")
            self.exit_code = 1
            if not self.done.done():
                self.done.set_result(False)

    def _input_callback(self, queue):
        """Subscription callback of one input: queue the value, process if a sample is complete."""
        append, decode, process = queue.append, decode_float64, self.process_ready
        others = [q for q in self._queues if q is not queue]

        def on_value(data) -> None:
            append(decode(data))
            if all(others):
                process()
        return on_value

    def _on_tick(self) -> None:
        if self.done.done() or not self._join():
            return
        m = self.membership
        if m is not None:
            if m.pending_resume() is not None:
                self._resume(*m.pending_resume())
            m.extra["joined"] = not self.awaiting_resume or self.inputs_matched()
            m.announce(self.k)
        self._watch_inputs()
        if not self.gate.ready():
            return
        self.process_ready()
        if not (self.lost_inputs or self.inputs_not_alive or self.awaiting_resume):
            self.stall(self.k, self.n_total, self.stall_extra())  # (a lost peer: said once)
