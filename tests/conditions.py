"""What the tests share: condition waits, the ROS domains of the graph tests, a short scenario
and checks (not a test module).

Every test that talks DDS takes its ``ROS_DOMAIN_ID`` from :func:`ros_domain`, which hands out
one domain per key (a module or a test) from one pool. Within a pytest process a key keeps its
domain; two keys never share one; two pytest processes on one machine never share one either:
each domain is claimed with an ``fcntl`` lock on a file in a directory all runs share, held for
the life of the process (the kernel releases it when the process ends, however it ends).

The pool: with the default port mapping a participant ``p`` on domain ``d`` listens on
``7400 + 250 d + {0, 1}`` (multicast) and ``7400 + 250 d + {10, 11} + 2 p`` (unicast), so the
ports of two domains never overlap while a domain has fewer than 120 participants. Domains
1..101 and 215..232 keep the first ``PARTICIPANTS_PER_DOMAIN`` participants' ports outside
Linux's ephemeral range (32768..60999), where a port any program asks the kernel for could
take one; domain 0 is left to whatever runs on the machine by hand.
"""

import dataclasses
import fcntl
import os
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Optional

import numpy as np
import pytest

from nfodd_bringup.scenarios import Scenario, load_scenario
from nfodd_common import constants as C
from nfodd_common import topics as T


def wait_for(condition, timeout_s: float = 60.0, what: str = "condition") -> None:
    """Poll ``condition()`` until true; fail after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, f"timed out after {timeout_s:g} s waiting for {what}"
        time.sleep(0.05)


#: the domains handed out, in the order a process tries them from its start
POOL = tuple(range(1, 102)) + tuple(range(215, 233))
#: participants a domain of the pool has room for below/above the ephemeral ports (the
#: graph is six processes and the test's own context; the launcher's check adds one)
PARTICIPANTS_PER_DOMAIN = 32
#: the environment variable naming the pool domain a process starts from (else its pid does)
BASE_ENV = "NFODD_TEST_DOMAIN_BASE"
#: where the claims of all pytest processes on this machine are
LOCK_DIR = Path(tempfile.gettempdir()) / "nfodd-test-domains"


def dds_ports(domain: int, participants: int = PARTICIPANTS_PER_DOMAIN) -> set:
    """UDP ports the default RTPS port mapping gives ``participants`` participants of ``domain``."""
    base = 7400 + 250 * domain
    ports = {base, base + 1}
    for p in range(participants):
        ports.update((base + 10 + 2 * p, base + 11 + 2 * p))
    return ports


class DomainPool:
    """Domains of :data:`POOL`, one per key, claimed against other processes in ``lock_dir``."""

    def __init__(self, lock_dir: Path = LOCK_DIR, base=None):
        self.lock_dir = Path(lock_dir)
        if base is None:
            base = os.environ.get(BASE_ENV)
        if base is None:
            self.start = os.getpid() % len(POOL)
        else:
            try:
                self.start = POOL.index(int(base))
            except ValueError:
                raise ValueError(f"{BASE_ENV}={base!r}: not a domain of the test pool "
                                 f"(1..101 or 215..232)") from None
        self.domains: dict = {}  # key -> domain
        self._locks: dict = {}  # domain -> open file descriptor holding the claim

    def domain(self, key: str) -> int:
        """The domain of ``key``: the same for every call in this process, no other key's."""
        if key not in self.domains:
            self.domains[key] = self._claim()
        return self.domains[key]

    def _claim(self) -> int:
        self.lock_dir.mkdir(parents=True, exist_ok=True)
        for i in range(len(POOL)):
            d = POOL[(self.start + i) % len(POOL)]
            if d in self._locks:
                continue
            fd = os.open(self.lock_dir / f"{d}.lock", os.O_RDWR | os.O_CREAT, 0o666)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                continue
            os.ftruncate(fd, 0)
            os.write(fd, f"{os.getpid()}\n".encode())
            self._locks[d] = fd
            return d
        raise RuntimeError(f"every test ROS domain is claimed by another process ({self.lock_dir})")

    def release(self) -> None:
        """Give every claimed domain back (a process's claims also end with it)."""
        for fd in self._locks.values():
            os.close(fd)
        self._locks.clear()
        self.domains.clear()


_POOL = None


def ros_domain(key: str) -> int:
    """This pytest process's own ROS_DOMAIN_ID for ``key`` (a module, or a test that needs one
    of its own), from the pool the whole machine's test runs share."""
    global _POOL
    if _POOL is None:
        _POOL = DomainPool()
    return _POOL.domain(key)


def domain_env(domain: int):
    """Generator for a module fixture: ROS_DOMAIN_ID set to ``domain`` while the module runs."""
    old = os.environ.get("ROS_DOMAIN_ID")
    os.environ["ROS_DOMAIN_ID"] = str(domain)
    yield
    if old is None:
        os.environ.pop("ROS_DOMAIN_ID", None)
    else:
        os.environ["ROS_DOMAIN_ID"] = old


def short_scenario(duration_s: float = 0.8, seed: Optional[int] = 3,
                   identification_end_s: float = 0.3, control_start_s: float = 0.4) -> Scenario:
    """flying-height-1650, ``duration_s`` long, the AIC's phases moved early (``seed`` None: the
    scenario file's seed)."""
    scn = load_scenario("flying-height-1650", seed=seed, duration_s=duration_s)
    params = {k: dict(v) for k, v in scn.params.items()}
    # control from 0.4 s: switched on at 0.3 s, 50 ms after take-off, the loop pulls the head to
    # 180 nm at 0.313 s (seed 3) and the plant's supervisor retracts it for the rest of the run
    params.setdefault("inverse_controller", {}).update(identification_end_s=identification_end_s,
                                                       control_start_s=control_start_s)
    return dataclasses.replace(scn, params=params)


def assert_bag_equals_run(data, ref, n: int) -> None:
    """A graph run's bag (``read_bag``) holds exactly the in-process run ``ref``: every per-sample
    topic ``n`` samples long, bit for bit, stamped on the sample grid; the same weight copies."""
    for topic in T.PER_SAMPLE_TOPICS:
        got, want = data.float64[topic], ref.signals[topic]
        assert len(got) == n, topic
        assert np.array_equal(got, want), \
            f"{topic}: first difference at sample {int(np.argmax(got != want))}"
        assert np.array_equal(data.log_time_ns[topic], np.arange(n) * C.SAMPLE_PERIOD_NS)
    for topic, (idx, w) in ref.weights.items():
        gidx, gw = data.weights[topic]
        assert np.array_equal(gidx, idx), topic
        assert np.array_equal(gw, w), topic


def mount_tmpfs(path: Path, size: str) -> None:
    """Make ``path`` a tmpfs of ``size`` (e.g. "1m", a disk that fills); skip without root."""
    path.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
                       capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a {size} tmpfs (needs root): {r.stderr.strip()}")


def graph_thread(scn, out_dir, domain_id: int, **kwargs):
    """
    Return an unstarted daemon thread that runs ``run_graph(scn, out_dir, ...)``, and its box.

    The box gets ``"res"`` (the run's result) or ``"err"`` (what it raised) once the run ended.
    """
    import threading

    from nfodd_bringup import graph as G
    box: dict = {}

    def run():
        try:
            box["res"] = G.run_graph(scn, out_dir, domain_id=domain_id, **kwargs)
        except BaseException as exc:  # noqa: BLE001
            box["err"] = exc

    return threading.Thread(target=run, daemon=True), box
