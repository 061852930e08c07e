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
Run identity: which run a node belongs to, and whether it may join the graph it finds.

Every node of the graph announces itself on :data:`RUN_TOPIC` (std_msgs/String, JSON
``{"run_id": str, "node": str, "sample": int, "pid": int, "host": str, "epoch": int}``, a
per-sample node adds ``"waits_for_recorder": bool``, its ``require_recorder``; the plant adds
``"held": bool``, ``"ldv_zero_nm": [disk, slider]`` (the true displacements of its sample 0,
where the LDV zeroed: a restarted ``ldv_sensors`` zeroes on them) and, while it resumes a
session, ``"resume_at": int``; RELIABLE,
TRANSIENT_LOCAL, depth 1: a late subscriber gets each live node's latest announcement at once).
``sample`` is how far the node got (samples processed, for the recorder samples recorded). A
per-sample node announces on its 0.25 s tick, also when nothing changed: the announcement is its
heartbeat, never per sample.

Liveliness of a peer (:meth:`RunMembership.judge`): a peer not heard for
:data:`~nfodd_common.constants.SAMPLE_LIVELINESS_LEASE_S` is looked at. On this host (the same
host name, boot and pid namespace) its process (``pid``) tells: gone (killed, or exited) is
lost at once; stopped (SIGSTOP) is lost once it stayed silent ``liveliness_grace_s``; running is
alive however late its heartbeat (a loaded machine; a hung process is the drive watchdog's). On
another host a peer silent for ``liveliness_grace_s`` is lost. A watcher whose own tick was late
does not judge peers by the silence it slept through.

Epochs (live sessions, see docs/architecture.md "Graph protocol"): a live session is cut into
epochs. When the plant holds the head parked for a lost peer and every peer is back, it
announces ``epoch`` e + 1 with ``resume_at`` R; each node drops what its input queues hold,
continues at sample R (:meth:`RunMembership.on_resume`) and announces epoch e + 1; once every
peer did, the plant publishes sample R. From then on the n-th message of a topic since the
resume is sample R + n, as from sample 0 at the start.

A node joins before it subscribes to its per-sample inputs. Nothing in the graph advances past
sample 0 before every node subscribed (the subscriber gates), so a node that finds a peer past
sample 0 came late (a restart, a stale node): its sample 0 would be the run's sample N. In an
experiment (a bounded run) it refuses in one line instead of joining shifted; in a live session
(``rejoin_ok``: duration 0, no ``run_id`` given) it *rejoins*: it subscribes, processes nothing
and waits for the plant's next epoch (``rejoining``). The recorder may join a run in progress
(``late_ok``): it places each message by its publisher's sequence number, not by counting, so it
needs every publisher of its inputs to be a node that announces itself here (a separate process,
whose n-th message over DDS is its sample n). A node whose ``run_id`` parameter is set (the nfodd
launcher sets it) also refuses any peer of another run (or of none: a stale node started by hand);
a node started by hand (``run_id`` empty) adopts the id of the first peer that has one.
"""

from __future__ import annotations

import json
import os
import socket
import time
from typing import Iterable, Optional

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String

from nfodd_common import topics as T
from nfodd_common.constants import SAMPLE_LIVELINESS_LEASE_S

#: the run announcement topic (belongs in nfodd_common.topics; kept here until it moves there)
RUN_TOPIC = T.NAMESPACE + "/run"
#: latched: a node joining later gets every live peer's last announcement (each writer keeps
#: its latest one)
RUN_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                     depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: the subscription's side: the topic has no key, so a reader's KEEP_LAST history is one queue
#: for all the writers; depth 1 kept only the last of a burst (the peers' latched announcements
#: come together when a node matches them, and a peer at sample 0 does not announce again), so a
#: node heard one peer of several and waited JOIN_MAX_WAIT_S for the rest
RUN_SUB_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE,
                         history=HistoryPolicy.KEEP_LAST, depth=100,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: how long (s, wall clock) a joining node waits for the publishers of its inputs to show.
#: DDS discovery has no "complete" event; a live peer shows within a few hundred ms on an idle
#: machine (first announcements at 100 ms intervals), but 2 s missed one on a loaded 2-core
#: machine. The wait ends at once when every expected peer was heard; in a launcher run they
#: all come up, so only a node started alone pays it in full.
JOIN_WAIT_S = 5.0
#: how long (s) a node waits for a publisher of its inputs that it sees in the ROS graph but
#: has not heard on RUN_TOPIC yet (the latched announcement follows the match); then it joins
JOIN_MAX_WAIT_S = 30.0
#: the node whose epochs the others follow (the graph's clock master)
EPOCH_OWNER = "plant_sim"
#: longest gap (s, wall clock) between two announcements of a per-sample node
HEARTBEAT_S = 0.5


def _host_key() -> str:
    """
    Return who can see this node's pid: the host name, its boot and the pid namespace.

    Two hosts, or two containers of one host, never share all three.
    """
    parts = [socket.gethostname()]
    for read in (lambda: open("/proc/sys/kernel/random/boot_id").read().strip(),
                 lambda: os.readlink("/proc/self/ns/pid")):
        try:
            parts.append(read())
        except OSError:
            parts.append("?")
    return "/".join(parts)


#: the announcement's ``host``: a peer with the same one is a process this node can look at
_HOST = _host_key()


def process_state(pid: int) -> str:
    """``gone`` (no such process, or a zombie), ``stopped`` (SIGSTOP, traced) or ``running``."""
    try:
        stat = open(f"/proc/{int(pid)}/stat", "rb").read().decode(errors="replace")
    except OSError:
        try:
            os.kill(int(pid), 0)
        except ProcessLookupError:
            return "gone"
        except (PermissionError, OSError):
            pass
        return "running"
    state = stat.rsplit(")", 1)[1].split()[0]
    if state in ("Z", "X", "x"):
        return "gone"
    return "stopped" if state in ("T", "t") else "running"


class RunMembership:
    """
    A node's announcement on :data:`RUN_TOPIC` and its join check.

    ``inputs``: the node's per-sample input topics; their publishers (from
    :data:`nfodd_common.topics.PER_SAMPLE_TOPICS`) are the peers to hear before deciding, and
    a publisher of one of them that is visible in the ROS graph is waited for (up to
    :data:`JOIN_MAX_WAIT_S`). :meth:`verdict` returns None while still listening, then ""
    (join) or the refusal line.
    """

    def __init__(self, node, run_id: str, inputs: Iterable[str] = (),
                 waits_for_recorder: Optional[bool] = None, late_ok: bool = False,
                 rejoin_ok: bool = False, grace_s: float = 10.0):
        self.node = node
        self.late_ok = late_ok
        self.rejoin_ok = rejoin_ok
        #: wall-clock seconds a silent peer (stopped, or on another host) is waited for
        self.grace_s = float(grace_s)
        #: True from a rejoin (a live session in progress) until the plant's next epoch
        self.rejoining = False
        #: this node's epoch (-1 while rejoining); what the plant adds to its announcement
        self.epoch = 0
        self.extra: dict = {}
        #: called with (resume sample, epoch) when the plant announces a new epoch
        self.on_resume = None
        self._last_pub = 0.0
        self._last_judge = time.monotonic()
        self._awake_since = self._last_judge
        #: the furthest peer's sample when a ``late_ok`` node joined a run in progress, else 0
        self.joined_at = 0
        self.waits_for_recorder = waits_for_recorder
        self.name = node.get_name()
        self.run_id = str(run_id)
        self.given = bool(self.run_id)
        self.inputs = [t for t in inputs if t in T.PER_SAMPLE_TOPICS]
        self.expected = {T.PER_SAMPLE_TOPICS[t][1] for t in self.inputs} - {self.name}
        #: {node name: its latest announcement}
        self.peers: dict = {}
        self._t0 = time.monotonic()
        #: {node name: when it was first seen publishing an input, not heard on RUN_TOPIC}
        self._unheard_since: dict = {}
        self._sample = None
        self._pub = node.create_publisher(String, RUN_TOPIC, RUN_QOS)
        node.create_subscription(String, RUN_TOPIC, self._on_announcement, RUN_SUB_QOS)
        self.announce(0)

    def _on_announcement(self, msg) -> None:
        try:
            d = json.loads(msg.data)
            name, run_id, sample = str(d["node"]), str(d["run_id"]), int(d["sample"])
        except (ValueError, KeyError, TypeError):
            return  # not ours
        if name == self.name:
            return
        old = self.peers.get(name)
        pid, host = d.get("pid"), d.get("host")
        p = {"run_id": run_id, "sample": sample,
             "waits_for_recorder": d.get("waits_for_recorder"), "pid": pid, "host": host,
             "epoch": int(d.get("epoch", 0)), "held": bool(d.get("held", False)),
             "resume_at": d.get("resume_at"), "joined": bool(d.get("joined", False)),
             "ldv_zero_nm": d.get("ldv_zero_nm"),
             "t": time.monotonic(),
             "restarted": False}
        if old is not None:
            # a new process under the same name: the old one is gone (restarted)
            p["restarted"] = old["restarted"] or (pid is not None and old["pid"] is not None
                                                  and (pid, host) != (old["pid"], old["host"]))
        self.peers[name] = p
        if self.on_resume is not None and self.pending_resume() is not None:
            self.on_resume(*self.pending_resume())

    def pending_resume(self) -> Optional[tuple]:
        """(sample R, epoch) when the plant resumes at an epoch after this node's, else None."""
        p = self.peers.get(EPOCH_OWNER)
        if (not self.rejoin_ok or p is None or p["resume_at"] is None
                or p["epoch"] <= self.epoch):
            return None
        return int(p["resume_at"]), int(p["epoch"])

    def _visible(self) -> set:
        """Names of the nodes the ROS graph shows publishing one of the inputs."""
        names = set()
        for t in self.inputs:
            names.update(i.node_name for i in self.node.get_publishers_info_by_topic(t))
        return names - {self.name}

    def announce(self, sample: int, force: bool = False) -> None:
        """
        Publish this node's run id and progress if it changed.

        Also with ``force``, or when a heartbeat is due (:data:`HEARTBEAT_S`).
        """
        now = time.monotonic()
        if sample == self._sample and not force and now - self._last_pub < HEARTBEAT_S:
            return
        self._sample = sample
        self._last_pub = now
        d = {"run_id": self.run_id, "node": self.name, "sample": int(sample),
             "pid": os.getpid(), "host": _HOST, "epoch": int(self.epoch), **self.extra}
        if self.waits_for_recorder is not None:
            d["waits_for_recorder"] = bool(self.waits_for_recorder)
        self._pub.publish(String(data=json.dumps(d)))

    def judge(self, name: str) -> Optional[str]:
        """
        None while peer ``name`` is alive (or was never heard), else why it is lost.

        See the module docstring: silent for the lease, then its process decides on this
        host; elsewhere (or with no pid) only ``grace_s`` of silence does.
        """
        p = self.peers.get(name)
        if p is None:
            return None
        now = time.monotonic()
        if p["restarted"]:
            return "restarted (a new process announced itself)"
        silent = now - max(p["t"], self._awake_since)
        if silent < SAMPLE_LIVELINESS_LEASE_S:
            return None
        if p["pid"] is not None and p["host"] == _HOST:
            state = process_state(p["pid"])
            if state == "gone":
                return f"process {p['pid']} is gone: killed or exited"
            if state == "running":
                return None  # late, not dead (a hung process is the drive watchdog's)
            if silent >= self.grace_s:
                return f"process {p['pid']} stopped for {silent:.1f} s (grace {self.grace_s:g} s)"
            return None
        if silent >= self.grace_s:
            return f"not heard for {silent:.1f} s (grace {self.grace_s:g} s)"
        return None

    def silence(self, name: str) -> float:
        """Wall-clock seconds peer ``name`` has not been heard (0 if never heard)."""
        p = self.peers.get(name)
        if p is None:
            return 0.0
        return max(0.0, time.monotonic() - max(p["t"], self._awake_since))

    def judging(self) -> None:
        """
        Call once per watcher tick: a tick that came late restarts the silence clock.

        The watcher itself slept; what it did not hear then says nothing about its peers.
        """
        now = time.monotonic()
        if now - self._last_judge > SAMPLE_LIVELINESS_LEASE_S:
            self._awake_since = now
        self._last_judge = now

    def forget(self, name: str) -> None:
        """Forget peer ``name`` (lost): its next announcement is a new process."""
        self.peers.pop(name, None)

    def unannounced(self) -> list:
        """Return the publishers of the inputs seen for JOIN_MAX_WAIT_S and never heard here."""
        now = time.monotonic()
        names = self._visible() - set(self.peers)
        for gone in set(self._unheard_since) - names:
            del self._unheard_since[gone]
        for n in names:
            self._unheard_since.setdefault(n, now)
        return sorted(n for n in names if now - self._unheard_since[n] >= JOIN_MAX_WAIT_S)

    @staticmethod
    def unannounced_line(names) -> str:
        """Return the recorder's refusal of publishers that never announced themselves."""
        return (f"refusing to record: {', '.join(names)} publish(es) the graph's topics but "
                f"never announced on {RUN_TOPIC} (the composed process, whose topics leave it "
                "only while a subscriber outside is matched, so their message numbers are not "
                "its samples): record it with its own bag_dir, or with ros2 bag record "
                "--use-sim-time")

    def not_waiting_for_recorder(self) -> list:
        """Names of the peers heard that do not wait for a recorder (require_recorder false)."""
        return sorted(n for n, p in self.peers.items() if p.get("waits_for_recorder") is False)

    def verdict(self) -> Optional[str]:
        """None: still listening; "": join; else the one-line reason to refuse."""
        waited = time.monotonic() - self._t0
        heard = set(self.peers)
        if not self.expected <= heard and waited < JOIN_WAIT_S:
            return None
        if self._visible() - heard and waited < JOIN_MAX_WAIT_S:
            return None  # a live publisher of an input, its announcement not here yet
        for name, p in sorted(self.peers.items()):
            # a node given its run id (by the launcher) accepts only peers of that run; a
            # hand-started one (no id) only refuses peers of two different runs
            if self.given and p["run_id"] != self.run_id:
                other = f"run {p['run_id']}" if p["run_id"] else "no run id (started by hand)"
                return (f"refusing to join: this node belongs to run {self.run_id} but {name} "
                        f"on this domain has {other}")
        ahead = [(p["sample"], name) for name, p in self.peers.items() if p["sample"] > 0]
        unheard = sorted(self._visible() - heard)
        if self.late_ok and unheard and not self.given:  # (the launcher's nodes all announce)
            return self.unannounced_line(unheard)
        if ahead and self.late_ok:
            self.joined_at = max(ahead)[0]
        elif ahead and self.rejoin_ok and not self.given:
            self.rejoining = True
            self.epoch = -1
        elif ahead:
            sample, name = max(ahead)
            run = self.run_id or next((p["run_id"] for p in self.peers.values() if p["run_id"]),
                                      "")
            return (f"refusing to join: the run{' ' + run if run else ''} is already at sample "
                    f"{sample} ({name}); a node cannot rejoin a run in progress (its sample 0 "
                    f"would be the run's sample {sample}): start a new run")
        if not self.run_id:
            self.run_id = next((p["run_id"] for _, p in sorted(self.peers.items())
                                if p["run_id"]), "")
            if self.run_id:
                self._sample = None
                self.announce(0)
        return ""
