"""The test ROS domain pool of tests/conditions.py: one domain per key, none shared by two
pytest processes, and no DDS port of one domain on another's or in the ephemeral range."""

import itertools
import re
import subprocess
import sys
from pathlib import Path

import pytest

from conditions import POOL, DomainPool, dds_ports  # tests/conditions.py

TESTS = Path(__file__).resolve().parent


def ephemeral_ports() -> range:
    try:
        lo, hi = map(int, Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split())
    except OSError:
        lo, hi = 32768, 60999  # the Linux default
    return range(lo, hi + 1)


def test_no_port_of_a_pool_domain_is_another_domains_or_ephemeral():
    ports = {d: dds_ports(d) for d in POOL}
    eph = ephemeral_ports()
    for d, mine in ports.items():
        assert all(0 < p <= 65535 and p not in eph for p in mine), d
    for a, b in itertools.combinations(POOL, 2):
        assert not ports[a] & ports[b], (a, b)
    assert 0 not in POOL  # the default domain is for what runs on the machine by hand
    # the second participant of a domain listens two ports above the first
    assert {7400 + 250 * 5 + 12, 7400 + 250 * 5 + 13} <= dds_ports(5)


def test_a_key_keeps_its_domain_and_keys_do_not_share(tmp_path):
    pool = DomainPool(tmp_path, base=POOL[-2])
    a, b, c = (pool.domain(k) for k in ("test_a", "test_b", "test_b.stale"))
    assert len({a, b, c}) == 3 and {a, b, c} <= set(POOL)
    assert (a, b, c) == (POOL[-2], POOL[-1], POOL[0])  # from the base, round the pool
    assert pool.domain("test_a") == a and pool.domain("test_b") == b


def test_two_pools_never_share_a_domain(tmp_path):
    first = DomainPool(tmp_path, base=7)
    mine = {first.domain(k) for k in "abc"}
    second = DomainPool(tmp_path, base=7)  # same base, its own claims (an flock per open file)
    theirs = {second.domain(k) for k in "abc"}
    assert mine == {7, 8, 9} and theirs == {10, 11, 12}
    first.release()
    assert DomainPool(tmp_path, base=7).domain("a") == 7  # given back, it is free again


def test_a_concurrent_process_gets_other_domains(tmp_path):
    pool = DomainPool(tmp_path, base=40)
    mine = {pool.domain(k) for k in ("test_graph", "test_live")}
    code = ("import sys; sys.path.insert(0, sys.argv[1]); from conditions import DomainPool; "
            "p = DomainPool(sys.argv[2], base=40); "
            "print(*(p.domain(k) for k in ('test_graph', 'test_live')))")
    out = subprocess.run([sys.executable, "-c", code, str(TESTS), str(tmp_path)],
                         capture_output=True, text=True, timeout=60, check=True).stdout
    assert mine == {40, 41} and set(map(int, out.split())) == {42, 43}


def test_every_domain_claimed_is_an_error(tmp_path):
    holder = DomainPool(tmp_path, base=1)
    for k in range(len(POOL)):
        holder.domain(str(k))
    with pytest.raises(RuntimeError, match="every test ROS domain is claimed"):
        DomainPool(tmp_path, base=1).domain("x")


def test_a_base_outside_the_pool_is_refused(tmp_path, monkeypatch):
    monkeypatch.setenv("NFODD_TEST_DOMAIN_BASE", "150")
    with pytest.raises(ValueError, match=r"NFODD_TEST_DOMAIN_BASE='150': not a domain"):
        DomainPool(tmp_path)
    monkeypatch.setenv("NFODD_TEST_DOMAIN_BASE", "215")
    assert DomainPool(tmp_path).domain("k") == 215


def test_no_test_module_picks_its_own_domain():
    for path in TESTS.glob("test_*.py"):
        text = path.read_text()
        assert not re.search(r"DOMAIN\w* = \d|getpid\(\)[^\n]*% *\d", text), path.name
        assert not re.search(r"DOMAIN \+ \d", text), path.name
