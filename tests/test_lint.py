"""The packages' own checks, as ROS 2 packages carry them (ament_flake8 / ament_xmllint style)."""

import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = sorted(p.parent for p in (ROOT / "src").glob("*/package.xml"))
PYTHON_PACKAGES = [p for p in PACKAGES
                   if ET.parse(p / "package.xml").getroot().findtext("export/build_type")
                   == "ament_python"]
LINTERS = ("flake8", "pep257")

#: (package, linter) pairs that do not pass yet: the tree-wide reflow (line length, docstring
#: style) comes after the merge. Strict: once a pair is clean its test XPASSes, which fails,
#: and the pair must be taken off this list so it stays clean.
NOT_YET_CLEAN: set = set()


def _lint_params():
    for pkg in PYTHON_PACKAGES:
        for linter in LINTERS:
            marks = ([pytest.mark.xfail(strict=True, reason="reflow pending")]
                     if (pkg.name, linter) in NOT_YET_CLEAN else [])
            yield pytest.param(pkg, linter, marks=marks, id=f"{pkg.name}-{linter}")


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
        # the linter tests of the ament_python package template (ros2 pkg create)
        for linter in LINTERS:
            assert (pkg / "test" / f"test_{linter}.py").is_file(), f"test/test_{linter}.py"
        test_depends = {e.text for e in root.findall("test_depend")}
        assert {"ament_flake8", "ament_pep257", "python3-pytest"} <= test_depends
        # and the license and package.xml checks a stock ROS 2 Jazzy runs in colcon test
        for linter in ("copyright", "xmllint"):
            assert (pkg / "test" / f"test_{linter}.py").is_file(), f"test/test_{linter}.py"
            assert f"ament_{linter}" in test_depends, f"test_depend ament_{linter}"
        assert "tests_require=[\"pytest\"]" in (pkg / "setup.py").read_text()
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


#: The call each package's test/test_<linter>.py makes (the ament_python package template).
LINTER_CALLS = {
    "flake8": "from ament_flake8.main import main; raise SystemExit(main(argv=[]))",
    "pep257": "from ament_pep257.main import main; raise SystemExit(main(argv=['.', 'test']))",
}


@pytest.mark.parametrize("pkg, linter", list(_lint_params()))
def test_package_linters(pkg, linter):
    # what `colcon test` runs, from the package directory, without a nested pytest per package
    pytest.importorskip(f"ament_{linter}")
    r = subprocess.run([sys.executable, "-c", LINTER_CALLS[linter]], cwd=pkg,
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-2000:]


# The rooms (docs/architecture.md): which package may import what.
ROS = {"rclpy", "rcl_interfaces", "std_msgs", "std_srvs", "diagnostic_msgs", "rosgraph_msgs",
       "builtin_interfaces", "nfodd_interfaces", "nfodd_ros"}
CORE_PACKAGES = ("nfodd_plant_sim", "nfodd_sensors", "nfodd_aic")


def _imported_top_names(path: Path) -> set:
    import ast
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.add(node.module.split(".")[0])
    return out


def _modules(pkg: str):
    return sorted((ROOT / "src" / pkg / pkg).glob("*.py"))


def test_rooms_nfodd_common_and_cores_import_no_ros():
    for pkg in ("nfodd_common",) + CORE_PACKAGES:
        for mod in _modules(pkg):
            if mod.name.endswith("_node.py"):
                continue
            bad = _imported_top_names(mod) & (ROS | {"nfodd_bringup"} | set(CORE_PACKAGES) - {pkg})
            assert not bad, f"{pkg}/{mod.name} imports {sorted(bad)}"
    common = set().union(*(_imported_top_names(m) for m in _modules("nfodd_common")))
    assert not common & {p.name for p in PACKAGES} - {"nfodd_common"}, "nfodd_common is the root"


def test_rooms_nfodd_ros_holds_no_physics():
    for mod in _modules("nfodd_ros"):
        bad = _imported_top_names(mod) & (set(CORE_PACKAGES) | {"nfodd_bringup", "numpy", "scipy"})
        assert not bad, f"nfodd_ros/{mod.name} imports {sorted(bad)}"


def test_rooms_nodes_import_their_core_and_nfodd_ros_only():
    nodes = [m for pkg in CORE_PACKAGES for m in _modules(pkg) if m.name.endswith("_node.py")]
    assert len(nodes) == 4
    for mod in nodes:
        names = _imported_top_names(mod)
        own = mod.parent.name
        assert "nfodd_ros" in names, mod.name
        bad = names & ((set(CORE_PACKAGES) - {own}) | {"nfodd_bringup"})
        assert not bad, f"{own}/{mod.name} imports {sorted(bad)}"


def _relative_imports(path: Path, level: int) -> set:
    """Return the modules ``path`` imports with ``level`` leading dots (``from .x import``)."""
    import ast
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.level == level:
            if node.module:
                out.add(node.module.split(".")[0])
            else:
                out.update(a.name for a in node.names)
    return out


#: nfodd_bringup/sweep, in import order: a module imports only the modules before it (the
#: workers import `task` and what it needs, never the cluster, the CLI or matplotlib).
SWEEP_MODULES = ("bars", "plan", "journal", "task", "summary", "report", "execute", "cli")
#: the ROS processes of nfodd_bringup (and the launcher): the ROS-free rooms do not import them
BRINGUP_ROS_MODULES = {"recorder_node", "composed", "graph"}


def test_rooms_sweep_modules_import_only_the_ones_before_them():
    sweep = ROOT / "src" / "nfodd_bringup" / "nfodd_bringup" / "sweep"
    found = {m.stem for m in sweep.glob("*.py")} - {"__init__"}
    assert found == set(SWEEP_MODULES), "list a new sweep module in SWEEP_MODULES"
    for i, name in enumerate(SWEEP_MODULES):
        inside = _relative_imports(sweep / f"{name}.py", 1)
        later = inside & set(SWEEP_MODULES[i:])
        assert not later, f"sweep/{name}.py imports sweep/{sorted(later)} (listed after it)"


def test_rooms_sweep_and_bag_are_ros_free():
    bringup = ROOT / "src" / "nfodd_bringup" / "nfodd_bringup"
    for sub in ("sweep", "bag"):
        for mod in sorted((bringup / sub).glob("*.py")):
            bad = _imported_top_names(mod) & ROS
            bad |= _relative_imports(mod, 2) & BRINGUP_ROS_MODULES
            assert not bad, f"nfodd_bringup/{sub}/{mod.name} imports {sorted(bad)}"


def test_cores_declare_named_state_not_slot_numbers():
    """The cores name their state (nfodd_common.state), no `(A, B) = range(2)` layouts."""
    import ast
    for pkg in ("nfodd_common", "nfodd_plant_sim", "nfodd_sensors", "nfodd_aic", "nfodd_bringup"):
        for mod in _modules(pkg):
            for node in ast.walk(ast.parse(mod.read_text())):
                if (isinstance(node, ast.Assign) and isinstance(node.value, ast.Call)
                        and getattr(node.value.func, "id", None) == "range"
                        and any(isinstance(t, ast.Tuple) for t in node.targets)):
                    raise AssertionError(f"{pkg}/{mod.name}:{node.lineno}: a slot layout")
