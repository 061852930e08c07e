"""A user-space delay line between two TUN devices, for kernels without ``tc netem``.

    python tests/delay_line.py TUN_A TUN_B DELAY_MS

creates the TUN devices ``TUN_A`` and ``TUN_B`` (IP packets, no header), prints ``ready``, then
copies every packet read from one to the other ``DELAY_MS`` after it was read (a heap ordered
by due time, so the order of the packets is kept), until SIGTERM / SIGINT. The devices go with
the process. The caller moves each into a namespace and addresses it (:class:`DelayedPair`
in tests/netns_pair.py). Not a test module: the benchmark's stand-in for ``netem delay`` where
the kernel lacks sch_netem; the copy itself costs a wake-up and two system calls per packet,
so its 0 ms run is the baseline the delayed runs compare with.
"""

from __future__ import annotations

import fcntl
import heapq
import os
import select
import signal
import struct
import sys
import time

_TUNSETIFF = 0x400454CA
_IFF_TUN = 0x0001
_IFF_NO_PI = 0x1000


def open_tun(name: str) -> int:
    fd = os.open("/dev/net/tun", os.O_RDWR | os.O_NONBLOCK)
    fcntl.ioctl(fd, _TUNSETIFF, struct.pack("16sH", name.encode(), _IFF_TUN | _IFF_NO_PI))
    return fd


def relay(fd_a: int, fd_b: int, delay_s: float) -> None:
    other = {fd_a: fd_b, fd_b: fd_a}
    fds = [fd_a, fd_b]
    due: list = []
    seq = 0
    while True:
        now = time.monotonic()
        while due and due[0][0] <= now:
            _, _, fd, pkt = heapq.heappop(due)
            try:
                os.write(fd, pkt)
            except OSError:
                pass  # the device is down or its queue full: the packet is lost, as on a wire
        # select, not poll: its timeout has microseconds (poll rounds up to a millisecond)
        timeout_s = None if not due else max(0.0, due[0][0] - now)
        ready, _, _ = select.select(fds, [], [], timeout_s)
        for fd in ready:
            while True:
                try:
                    pkt = os.read(fd, 65536)
                except (BlockingIOError, OSError):
                    break
                seq += 1
                heapq.heappush(due, (time.monotonic() + delay_s, seq, other[fd], pkt))


def _stop(signum, frame):  # noqa: ARG001
    raise SystemExit(0)  # a handler that returns would leave select() to wait on


def main(argv=None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 3:
        print(__doc__.strip().splitlines()[2].strip(), file=sys.stderr)
        return 2
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, _stop)
    fd_a, fd_b = open_tun(args[0]), open_tun(args[1])
    print("ready", flush=True)
    relay(fd_a, fd_b, float(args[2]) / 1e3)
    return 0


if __name__ == "__main__":
    sys.exit(main())
