"""The node graph across two "hosts": two network namespaces joined by a veth pair.

plant_sim and ldv_sensors run in namespace ``a`` (10.77.0.1), adaptive_modeler,
inverse_controller and the recorder in ``b`` (10.77.0.2); the only link between them is the
veth pair, and DDS is UDPv4 only (tests/netns_pair.py says why). Needs root and iproute2: the
module skips, saying why, where the namespaces cannot be made.

1. the run across the link equals the in-process run sample for sample; the link carried at
   least every sample of every topic that crosses it (so no shared-memory shortcut), and the
   achieved real-time factor is reported (never asserted: benchmarks/bench_two_hosts.py);
2. the launcher's guards hold under ``ip netns exec``: the domain check looks inside the
   namespace (where the host's own check sees nothing), and a node whose launcher is killed
   stops (the node's parent is the launcher: ``ip netns exec`` execs in place).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

rclpy = pytest.importorskip("rclpy")

from nfodd_bringup import graph as G  # noqa: E402
from nfodd_bringup.bag import read_bag  # noqa: E402
from nfodd_bringup.inprocess import run_inprocess  # noqa: E402
from nfodd_common import constants as C  # noqa: E402
from nfodd_common import topics as T  # noqa: E402
from conditions import assert_bag_equals_run, domain_env  # noqa: E402  tests/conditions.py
from conditions import ros_domain, short_scenario, wait_for  # noqa: E402
from netns_pair import NetnsPair, cannot_make  # noqa: E402  tests/netns_pair.py

DOMAIN = ros_domain("test_two_hosts")  # no other test's, on any run (the host-side check sees it)
#: the nodes of each "host"
HOST_A = ("plant_sim", "ldv_sensors")
HOST_B = ("adaptive_modeler", "inverse_controller", "recorder")
#: least bytes one sample of a Float64 topic puts on the wire: an RTPS DATA submessage
#: (24 bytes of header) with its serialised payload (4 encapsulation + 8 data); datagram,
#: RTPS and INFO_TS headers come on top
MIN_BYTES_PER_SAMPLE = 36


@pytest.fixture(scope="module", autouse=True)
def _domain():
    yield from domain_env(DOMAIN)


@pytest.fixture(scope="module")
def pair():
    why = cannot_make()
    if why:
        pytest.skip(f"two-host test needs network namespaces: {why}")
    p = NetnsPair(tag=str(os.getpid()))
    try:
        p.open()
    except subprocess.CalledProcessError as exc:
        p.close()
        pytest.skip(f"cannot make network namespaces here: {' '.join(exc.cmd)}: "
                    f"{(exc.stderr or '').strip()}")
    try:
        yield p
    finally:
        p.close()


def crossing_topics() -> list:
    """Per-sample topics published on one host and subscribed (recorder included) on the other."""
    host = {name: "a" for name in HOST_A} | {name: "b" for name in HOST_B}
    out = []
    for topic, (_, publisher, _) in T.PER_SAMPLE_TOPICS.items():
        subs = T.EXPECTED_SUBSCRIBERS.get(topic, ())
        if any(host[s] != host[publisher] for s in subs):
            out.append(topic)
    return out


def test_two_hosts_equals_inprocess(tmp_path, pair, capsys, record_property):
    scn = short_scenario(duration_s=0.6)
    scn.params.setdefault("ldv_sensors", {}).update(dropout_probability=1e-3,
                                                    dropout_max_samples=20)
    ref = run_inprocess(scn)
    n = C.samples(scn.duration_s)
    wrap = {name: pair.node_prefix(pair.a) for name in HOST_A}
    wrap.update({name: pair.node_prefix(pair.b) for name in HOST_B})
    sent0 = pair.link_bytes()
    res = G.run_graph(scn, tmp_path, domain_id=DOMAIN, wrap=wrap)
    sent = pair.link_bytes() - sent0

    data = read_bag(res.bag_dir)
    assert_bag_equals_run(data, ref, n)
    assert data.custom_data["run_id"] == res.run_id
    assert data.custom_data["sample_gaps"] == "[]"
    assert not data.truncated
    assert all(rc is not None for rc in res.returncodes.values())

    # the samples went over the veth pair, not through /dev/shm
    crossing = crossing_topics()
    assert T.PZT_DRIVE in crossing and T.PLANT_DISK_NM in crossing  # both directions
    floor = n * len(crossing) * MIN_BYTES_PER_SAMPLE
    assert sent >= floor, f"only {sent} bytes crossed the link; {len(crossing)} topics x {n} " \
        f"samples need at least {floor}"

    rtf = scn.duration_s / res.wall_s
    record_property("real_time_factor", round(rtf, 4))
    record_property("link_bytes", sent)
    with capsys.disabled():
        load = os.getloadavg()[0]
        print(f"\n[two hosts] {scn.duration_s:g} s simulated in {res.wall_s:.2f} s wall: "
              f"real-time factor {rtf:.3f} (in-process {ref.real_time_factor:.2f}); "
              f"{sent / 1e6:.1f} MB over the veth pair; load average {load:.1f}")


def _alive(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie waiting for its new parent to reap it does not)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state not in ("Z", "X")


#: a stand-in launcher: starts one node under a prefix with itself as NFODD_PARENT_PID
_LAUNCHER = """
import os, subprocess, sys
env = dict(os.environ, NFODD_PARENT_PID=str(os.getpid()))
p = subprocess.Popen(sys.argv[1:], env=env, stdin=subprocess.DEVNULL,
                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
print(p.pid, flush=True)
p.wait()
"""


def test_launcher_guards_hold_inside_a_namespace(tmp_path, pair):
    params = tmp_path / "params.yaml"
    params.write_text(short_scenario().to_params_yaml())
    prefix = pair.node_prefix(pair.a)
    exe = G.executable("nfodd_plant_sim", "plant_sim")
    # the plant waits for its subscribers, the recorder among them: it stays up, in /nfodd
    launcher = subprocess.Popen([sys.executable, "-c", _LAUNCHER, *prefix, str(exe),
                                 "--ros-args", "--params-file", str(params),
                                 "-p", "use_sim_time:=true", "-p", "require_recorder:=true"],
                                stdout=subprocess.PIPE, text=True)
    node_pid = None
    try:
        node_pid = int(launcher.stdout.readline())
        found: list = []

        def seen() -> bool:
            assert _alive(node_pid), "plant_sim exited (its parent is not the launcher?)"
            found[:] = G.stale_nodes_under([prefix], DOMAIN)
            return bool(found)

        wait_for(seen, timeout_s=120, what="plant_sim in the namespace's domain")
        assert found == ["/nfodd/plant_sim"]
        # from the host's network the node is invisible: the check has to look in the namespace
        assert G.stale_nodes(DOMAIN, wait_s=1.0) == []
        with pytest.raises(G.GraphError, match="already has nfodd nodes"):
            G.run_graph(short_scenario(), tmp_path / "run", domain_id=DOMAIN,
                        wrap={name: prefix for name, _, _ in G.NODES})

        launcher.send_signal(signal.SIGKILL)  # no teardown: the node must notice by itself
        launcher.wait(timeout=30)
        wait_for(lambda: not _alive(node_pid), timeout_s=60,
                 what="plant_sim to stop after its launcher was killed")
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.wait()
        if node_pid is not None and _alive(node_pid):
            os.kill(node_pid, signal.SIGKILL)
