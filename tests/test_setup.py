"""scripts/setup.sh: a second run on a set-up workspace is quick and changes nothing."""

import os
import subprocess
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_setup_again_changes_nothing():
    stamp = ROOT / "install" / ".nfodd-src-stamp"
    assert stamp.is_file(), "the suite runs on a workspace scripts/setup.sh has built"
    before = {p: p.stat().st_mtime_ns for p in (stamp, ROOT / ".venv" / ".nfodd-stamp")}
    t0 = time.monotonic()
    r = subprocess.run(["bash", "scripts/setup.sh"], cwd=ROOT, capture_output=True, text=True,
                       env={**os.environ, "NFODD_QUIET": "0"}, stdin=subprocess.DEVNULL)
    took = time.monotonic() - t0
    assert r.returncode == 0, r.stderr
    assert "workspace up to date" in r.stderr
    assert "PyPI wheels" in r.stderr or "system ROS 2" in r.stderr  # says which ROS it uses
    assert {p: p.stat().st_mtime_ns for p in before} == before
    assert took < 10.0
