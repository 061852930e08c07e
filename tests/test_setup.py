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


def _setup(*args, quiet):
    env = {**os.environ}
    env.pop("NFODD_QUIET", None)
    if quiet is not None:
        env["NFODD_QUIET"] = quiet
    return subprocess.run(["bash", "scripts/setup.sh", *args], cwd=ROOT, capture_output=True,
                          text=True, env=env, stdin=subprocess.DEVNULL)


def test_setup_quiet_modes_on_a_set_up_workspace():
    # the ./nfodd wrapper's default (auto): a workspace with nothing to do prints nothing
    r = _setup(quiet="auto")
    assert r.returncode == 0 and r.stderr == "", r.stderr
    r = _setup("--quiet", quiet=None)
    assert r.returncode == 0 and r.stderr == "", r.stderr
    r = _setup(quiet="1")
    assert r.returncode == 0 and r.stderr == "", r.stderr


def test_setup_bad_argument_is_one_line_exit_2():
    r = _setup("--frobnicate", quiet=None)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "--frobnicate" in lines[0], r.stderr


def test_setup_steps_report_their_elapsed_time(tmp_path):
    # a workspace of one trivial package beside this venv: the build and the kernel step each
    # print a start line and a "done in" line with the elapsed time, then the total
    import shutil
    for d in ("scripts", "requirements"):
        shutil.copytree(ROOT / d, tmp_path / d)
    (tmp_path / "scripts" / "warm_kernels.py").write_text("print('nothing to compile')\n")
    pkg = tmp_path / "src" / "nfodd_probe"
    (pkg / "nfodd_probe").mkdir(parents=True)
    (pkg / "nfodd_probe" / "__init__.py").write_text("")
    (pkg / "resource").mkdir()
    (pkg / "resource" / "nfodd_probe").write_text("")
    (pkg / "package.xml").write_text(
        '<?xml version="1.0"?>\n<package format="3"><name>nfodd_probe</name><version>0.0.0</version>'
        '<description>probe</description><maintainer email="m@example.org">m</maintainer>'
        '<license>Apache-2.0</license><export><build_type>ament_python</build_type></export>'
        '</package>\n')
    (pkg / "setup.py").write_text(
        "from setuptools import setup\nsetup(name='nfodd_probe', version='0.0.0', "
        "packages=['nfodd_probe'], data_files=[('share/ament_index/resource_index/packages', "
        "['resource/nfodd_probe']), ('share/nfodd_probe', ['package.xml'])])\n")
    venv_stamp = Path(os.environ.get("NFODD_VENV") or ROOT / ".venv") / ".nfodd-stamp"
    want = subprocess.run(
        ["bash", "-c", 'root=$1; mode=$2; source <(sed -n "/^hash_files()/,/^req_stamp=/p" '
         '"$root/scripts/setup.sh"); echo "$req_stamp"', "_", str(ROOT),
         venv_stamp.read_text().split("-")[0]], capture_output=True, text=True).stdout.strip()
    # never let this test reinstall the shared venv: it must be the one this setup.sh made
    assert venv_stamp.read_text().strip() == want, "the venv was set up by another setup.sh"
    env = {**os.environ, "NFODD_QUIET": "auto"}
    r = subprocess.run(["bash", str(tmp_path / "scripts" / "setup.sh")], cwd=tmp_path,
                       capture_output=True, text=True, env=env, stdin=subprocess.DEVNULL)
    assert r.returncode == 0, r.stderr
    lines = r.stderr.splitlines()
    assert not any("[1/3]" in ln for ln in lines), r.stderr  # the venv is up to date: no pip
    import re
    starts = [i for i, ln in enumerate(lines) if re.search(r"\[[23]/3\] .* \.\.\.$", ln)]
    assert len(starts) == 2, r.stderr
    for i in starts:
        assert re.fullmatch(r"nfodd setup:   done in \d+m\d\ds(: .*)?", lines[i + 1]), r.stderr
    assert re.fullmatch(r"nfodd setup: workspace ready in \d+m\d\ds", lines[-1]), r.stderr
    # and a second run has nothing to do, so it says nothing
    r = subprocess.run(["bash", str(tmp_path / "scripts" / "setup.sh")], cwd=tmp_path,
                       capture_output=True, text=True, env=env, stdin=subprocess.DEVNULL)
    assert r.returncode == 0 and r.stderr == "", r.stderr
