"""
Run identity: which run a node belongs to, and whether it may join the graph it finds.

Every node of the graph announces itself on :data:`RUN_TOPIC` (std_msgs/String, JSON
``{"run_id": str, "node": str, "sample": int}``; RELIABLE, TRANSIENT_LOCAL, depth 1: a late
subscriber gets each live node's latest announcement at once). ``sample`` is how far the node
got (samples processed, for the recorder samples recorded); it is re-announced at most every
tick (0.25 s) when it changed, never per sample.

A node joins before it subscribes to its per-sample inputs. Nothing in the graph advances past
sample 0 before every node subscribed (the subscriber gates), so a node that finds a peer past
sample 0 came late (a restart, a stale node): its sample 0 would be the run's sample N, and it
refuses in one line instead of joining shifted. A node whose ``run_id`` parameter is set (the
nfodd launcher sets it) also refuses a peer of another run; a node started by hand
(``run_id`` empty) adopts the id of the first peer that has one.
"""

from __future__ import annotations

import json
import time
from typing import Iterable, Optional

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String

from nfodd_common import topics as T

#: the run announcement topic (belongs in nfodd_common.topics; kept here until it moves there)
RUN_TOPIC = T.NAMESPACE + "/run"
#: latched: a node joining later gets every live peer's last announcement
RUN_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                     depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: how long (s, wall clock) a joining node waits to hear from the publishers of its inputs.
#: DDS discovery has no "complete" event; a node hears every live peer within a few hundred
#: ms on an idle machine (first announcements at 100 ms intervals), so 2 s covers a loaded
#: one. It returns at once when every expected peer was heard.
JOIN_WAIT_S = 2.0


class RunMembership:
    """
    A node's announcement on :data:`RUN_TOPIC` and its join check.

    ``expected``: the peers to hear before deciding (the publishers of the node's inputs);
    :meth:`verdict` returns None while still listening, then "" (join) or the refusal line.
    """

    def __init__(self, node, run_id: str, expected: Iterable[str] = ()):
        self.node = node
        self.name = node.get_name()
        self.run_id = str(run_id)
        self.given = bool(self.run_id)
        self.expected = set(expected) - {self.name}
        #: {node name: its latest announcement}
        self.peers: dict = {}
        self._t0 = time.monotonic()
        self._sample = None
        self._pub = node.create_publisher(String, RUN_TOPIC, RUN_QOS)
        node.create_subscription(String, RUN_TOPIC, self._on_announcement, RUN_QOS)
        self.announce(0)

    def _on_announcement(self, msg) -> None:
        try:
            d = json.loads(msg.data)
            name, run_id, sample = str(d["node"]), str(d["run_id"]), int(d["sample"])
        except (ValueError, KeyError, TypeError):
            return  # not ours
        if name != self.name:
            self.peers[name] = {"run_id": run_id, "sample": sample}

    def announce(self, sample: int) -> None:
        """Publish this node's run id and progress if the progress changed."""
        if sample == self._sample:
            return
        self._sample = sample
        self._pub.publish(String(data=json.dumps(
            {"run_id": self.run_id, "node": self.name, "sample": int(sample)})))

    def verdict(self) -> Optional[str]:
        """None: still listening; "": join; else the one-line reason to refuse."""
        heard = self.expected <= set(self.peers)
        if not heard and time.monotonic() - self._t0 < JOIN_WAIT_S:
            return None
        for name, p in sorted(self.peers.items()):
            if self.run_id and p["run_id"] and p["run_id"] != self.run_id:
                return (f"refusing to join: this node belongs to run {self.run_id} but {name} "
                        f"on this domain runs {p['run_id']}")
        ahead = [(p["sample"], name) for name, p in self.peers.items() if p["sample"] > 0]
        if ahead:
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
