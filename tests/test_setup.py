"""scripts/setup.sh: a second run on a set-up workspace does nothing."""

import os
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _tree_state(top: Path) -> dict:
    """Every path below ``top`` with its (mtime_ns, size); links are not followed."""
    state = {}
    for dirpath, dirnames, filenames in os.walk(top):
        for name in dirnames + filenames:
            p = Path(dirpath) / name
            st = p.lstat()
            state[p] = (st.st_mtime_ns, st.st_size)
    return state


def test_setup_again_changes_nothing():
    stamp = ROOT / "install" / ".nfodd-src-stamp"
    venv_stamp = Path(os.environ.get("NFODD_VENV") or ROOT / ".venv") / ".nfodd-stamp"
    assert stamp.is_file(), "the suite runs on a workspace scripts/setup.sh has built"
    assert venv_stamp.is_file(), "the suite runs with a venv scripts/setup.sh has set up"
    stamps = {p: (p.stat().st_mtime_ns, p.read_text()) for p in (stamp, venv_stamp)}
    install = _tree_state(ROOT / "install")
    r = subprocess.run(["bash", "scripts/setup.sh"], cwd=ROOT, capture_output=True, text=True,
                       env={**os.environ, "NFODD_QUIET": "0"}, stdin=subprocess.DEVNULL)
    assert r.returncode == 0, r.stderr
    assert "workspace up to date" in r.stderr
    assert "PyPI wheels" in r.stderr or "system ROS 2" in r.stderr  # says which ROS it uses
    # it did nothing: no build, no install, the stamps and the install tree untouched
    assert "colcon build" not in r.stderr and "installing" not in r.stderr, r.stderr
    assert {p: (p.stat().st_mtime_ns, p.read_text()) for p in stamps} == stamps
    after = _tree_state(ROOT / "install")
    assert after == install, sorted(set(after.items()) ^ set(install.items()))[:10]
