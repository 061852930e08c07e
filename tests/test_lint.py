"""The packages' own checks, as ROS 2 packages carry them (ament_flake8 / ament_xmllint style)."""

import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = sorted(p.parent for p in (ROOT / "src").glob("*/package.xml"))


def test_pyflakes_clean():
    pytest.importorskip("pyflakes")
    r = subprocess.run([sys.executable, "-m", "pyflakes", "src", "tests", "benchmarks"], cwd=ROOT,
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr


@pytest.mark.parametrize("pkg", PACKAGES, ids=[p.name for p in PACKAGES])
def test_package_xml_format3(pkg):
    root = ET.parse(pkg / "package.xml").getroot()
    assert root.tag == "package" and root.get("format") == "3"
    assert root.findtext("name") == pkg.name
    build_type = root.find("export/build_type").text
    if build_type == "ament_python":
        assert (pkg / "resource" / pkg.name).is_file(), "ament index marker"
        cfg = (pkg / "setup.cfg").read_text()
        assert f"$base/lib/{pkg.name}" in cfg, "console scripts must land where ros2 run looks"
    else:
        assert build_type == "ament_cmake"
    email = root.find("maintainer").get("email")
    assert "@" in email and "." in email.split("@")[1]  # catkin_pkg rejects a bare domain


def test_console_scripts_have_their_modules():
    import re
    for pkg in PACKAGES:
        setup = pkg / "setup.py"
        if not setup.exists():
            continue
        for name, module in re.findall(r'"(\w+) = ([\w.]+):main"', setup.read_text()):
            path = pkg / (module.replace(".", "/") + ".py")
            assert path.is_file(), f"{pkg.name}: console script {name} -> missing {path}"
