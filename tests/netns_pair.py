"""Two network namespaces joined by a veth pair: two "hosts" on one machine (not a test module).

:class:`NetnsPair` makes ``nfodd-<tag>-a`` and ``nfodd-<tag>-b`` (``tag`` defaults to this
process's pid, so parallel runs do not collide), one veth end in each with 10.77.0.1/24 and
10.77.0.2/24, the link and loopback up; nothing else (no default route, no bridge to the host).
:meth:`close` deletes both namespaces (their veth ends go with them) and is safe to call twice
or after a half-made setup. Needs root and iproute2; :func:`cannot_make` says why not, or "".

The DDS settings of a run across the pair live in :func:`node_prefix`: each node is started as
``ip netns exec NS env FASTDDS_BUILTIN_TRANSPORTS=UDPv4 ROS_STATIC_PEERS=<other end> <node>``
(both exec in place: the node's pid and parent stay the launcher's). UDPv4 only, because Fast
DDS's default shared-memory transport works through /dev/shm, which network namespaces share:
two participants on one machine would exchange their samples there and never touch the veth.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from typing import List, Optional

ADDR_A = "10.77.0.1"
ADDR_B = "10.77.0.2"
PREFIX_LEN = 24


def cannot_make() -> str:
    """Why namespaces cannot be made here ("" when they can)."""
    if shutil.which("ip") is None:
        return "iproute2 ('ip') is not installed"
    if os.geteuid() != 0:
        return "network namespaces need root (ip netns add); run as root, as CI does"
    return ""


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=check, timeout=30)


class NetnsPair:
    """Namespaces ``a`` and ``b``, veth ends ``veth_a`` (in ``a``) and ``veth_b`` (in ``b``)."""

    def __init__(self, tag: Optional[str] = None):
        tag = tag or str(os.getpid())
        self.a, self.b = f"nfodd-{tag}-a", f"nfodd-{tag}-b"
        self.veth_a, self.veth_b = f"nfv{tag}a"[:15], f"nfv{tag}b"[:15]
        self.made: List[str] = []

    def open(self) -> "NetnsPair":
        """Make the namespaces and the link (subprocess.CalledProcessError on failure)."""
        for ns in (self.a, self.b):
            _ip("netns", "add", ns)
            self.made.append(ns)
        _ip("link", "add", self.veth_a, "netns", self.a, "type", "veth",
            "peer", "name", self.veth_b, "netns", self.b)
        for ns, dev, addr in ((self.a, self.veth_a, ADDR_A), (self.b, self.veth_b, ADDR_B)):
            _ip("-n", ns, "addr", "add", f"{addr}/{PREFIX_LEN}", "dev", dev)
            _ip("-n", ns, "link", "set", "lo", "up")
            _ip("-n", ns, "link", "set", dev, "up")
        return self

    def close(self) -> None:
        """Delete both namespaces (and so the veth pair); never raises."""
        while self.made:
            _ip("netns", "del", self.made.pop(), check=False)

    def __enter__(self) -> "NetnsPair":
        try:
            return self.open()
        except BaseException:
            self.close()
            raise

    def __exit__(self, *exc) -> None:
        self.close()

    def netem_available(self) -> bool:
        """Whether this kernel has ``tc netem`` (sch_netem; not every kernel is built with it)."""
        p = subprocess.run(["tc", "-n", self.a, "qdisc", "add", "dev", self.veth_a, "root",
                            "netem", "delay", "0ms"], capture_output=True, timeout=30)
        subprocess.run(["tc", "-n", self.a, "qdisc", "del", "dev", self.veth_a, "root"],
                       capture_output=True, timeout=30)
        return p.returncode == 0

    def set_delay(self, delay_ms: float) -> None:
        """One-way ``tc netem`` delay ``delay_ms`` on both veth ends (0: none)."""
        for ns, dev in ((self.a, self.veth_a), (self.b, self.veth_b)):
            subprocess.run(["tc", "-n", ns, "qdisc", "del", "dev", dev, "root"],
                           capture_output=True, timeout=30)
            if delay_ms > 0:
                subprocess.run(["tc", "-n", ns, "qdisc", "add", "dev", dev, "root", "netem",
                                "delay", f"{delay_ms:g}ms"],
                               capture_output=True, text=True, check=True, timeout=30)

    def link_bytes(self) -> int:
        """Bytes sent so far over the veth pair, both directions (the kernel's counters)."""
        total = 0
        for ns, dev in ((self.a, self.veth_a), (self.b, self.veth_b)):
            out = _ip("-n", ns, "-j", "-s", "link", "show", "dev", dev).stdout
            total += int(json.loads(out)[0]["stats64"]["tx"]["bytes"])
        return total

    def node_prefix(self, ns: str, static_peers: bool = True) -> List[str]:
        """The command prefix that starts a node in ``ns`` with UDP-only DDS."""
        peer = ADDR_B if ns == self.a else ADDR_A
        env = ["FASTDDS_BUILTIN_TRANSPORTS=UDPv4"]
        if static_peers:
            env.append(f"ROS_STATIC_PEERS={peer}")
        return ["ip", "netns", "exec", ns, "env", *env]


class DelayLinePair(NetnsPair):
    """
    The same two namespaces, joined instead by TUN devices and a user-space delay line.

    tests/delay_line.py copies every packet from one side to the other ``delay_ms`` after it
    was sent (one-way: a round trip takes twice that): the stand-in for ``netem delay`` on
    kernels without it. The copy costs CPU and a wake-up per packet, so compare its delayed
    runs with its own 0 ms run, not with the veth pair.
    """

    def __init__(self, delay_ms: float, tag: Optional[str] = None):
        super().__init__(tag)
        self.veth_a, self.veth_b = self.veth_a.replace("nfv", "nft"), \
            self.veth_b.replace("nfv", "nft")
        self.delay_ms = float(delay_ms)
        self.relay: Optional[subprocess.Popen] = None

    def open(self) -> "DelayLinePair":
        for ns in (self.a, self.b):
            _ip("netns", "add", ns)
            self.made.append(ns)
        script = os.path.join(os.path.dirname(os.path.abspath(__file__)), "delay_line.py")
        self.relay = subprocess.Popen([sys.executable, script, self.veth_a, self.veth_b,
                                       f"{self.delay_ms:g}"], stdout=subprocess.PIPE,
                                      stdin=subprocess.DEVNULL, text=True)
        if self.relay.stdout.readline().strip() != "ready":
            raise RuntimeError(f"delay line did not start (exit {self.relay.wait()})")
        for ns, dev, addr in ((self.a, self.veth_a, ADDR_A), (self.b, self.veth_b, ADDR_B)):
            _ip("link", "set", dev, "netns", ns)
            _ip("-n", ns, "addr", "add", f"{addr}/{PREFIX_LEN}", "dev", dev)
            _ip("-n", ns, "link", "set", dev, "multicast", "on")
            _ip("-n", ns, "link", "set", "lo", "up")
            _ip("-n", ns, "link", "set", dev, "up")
        return self

    def close(self) -> None:
        if self.relay is not None and self.relay.poll() is None:
            self.relay.terminate()
            try:
                self.relay.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.relay.kill()
                self.relay.wait()
        super().close()

    def set_delay(self, delay_ms: float) -> None:
        raise NotImplementedError("a DelayLinePair's delay is fixed: make one per delay")
