"""package.xml's rosdep keys: each one has a known source on Jazzy (Ubuntu noble), and every import has a key.

KEY_SOURCES is where each key comes from, read from ros/rosdistro (jazzy/distribution.yaml, rosdep/base.yaml,
rosdep/python.yaml). To check one again: `rosdep resolve --os=ubuntu:noble --rosdistro=jazzy KEY`. A key added to
package.xml without a source here fails, and so does a source here that package.xml no longer declares.
"""
from __future__ import annotations

import ast
import re
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from conftest import ROOT

DISTRO = "rosdistro jazzy distribution.yaml"  # then ": <the repository that releases the package>"
KEY_SOURCES = {
    "rclpy": f"{DISTRO}: rclpy",  # rclpy.lifecycle is in rclpy: there is no rclpy_lifecycle package
    "lifecycle_msgs": f"{DISTRO}: rcl_interfaces",
    "rcl_interfaces": f"{DISTRO}: rcl_interfaces",
    "rosgraph_msgs": f"{DISTRO}: rcl_interfaces",
    "std_msgs": f"{DISTRO}: common_interfaces",
    "std_srvs": f"{DISTRO}: common_interfaces",
    "sensor_msgs": f"{DISTRO}: common_interfaces",
    "geometry_msgs": f"{DISTRO}: common_interfaces",
    "visualization_msgs": f"{DISTRO}: common_interfaces",
    "diagnostic_msgs": f"{DISTRO}: common_interfaces",
    "trajectory_msgs": f"{DISTRO}: common_interfaces",
    "action_msgs": f"{DISTRO}: rcl_interfaces",
    "builtin_interfaces": f"{DISTRO}: rcl_interfaces",
    "unique_identifier_msgs": f"{DISTRO}: unique_identifier_msgs",
    "ament_index_python": f"{DISTRO}: ament_index",
    "launch": f"{DISTRO}: launch",
    "launch_ros": f"{DISTRO}: launch_ros",
    "pinocchio": f"{DISTRO}: pinocchio",  # ros-jazzy-pinocchio, with its Python bindings
    "coal": f"{DISTRO}: coal",  # ros-jazzy-coal (formerly hpp-fcl)
    "python3-setuptools": "rosdep python.yaml",
    "python3-numpy": "rosdep python.yaml",
    "python3-yaml": "rosdep python.yaml",
    "python3-can": "rosdep python.yaml",
    "python3-matplotlib": "rosdep python.yaml",
    "python3-tqdm": "rosdep python.yaml",
    "python3-rosbags-pip": "rosdep python.yaml",  # a pip rule: rosbags has no Ubuntu package
    "python3-pytest": "rosdep python.yaml",
    "python3-hypothesis": "rosdep python.yaml",
    "can-utils": "rosdep base.yaml",  # candump in test/vcan
}
SOURCE_FORMAT = re.compile(rf"^({re.escape(DISTRO)}: [a-z0-9_-]+|rosdep base\.yaml|rosdep python\.yaml)$")

# third-party Python modules -> their key (a ROS package's module has the package's name, so it maps to itself)
MODULE_KEYS = {
    "numpy": "python3-numpy",
    "yaml": "python3-yaml",
    "can": "python3-can",
    "matplotlib": "python3-matplotlib",
    "tqdm": "python3-tqdm",
    "rosbags": "python3-rosbags-pip",
    "setuptools": "python3-setuptools",
    "pytest": "python3-pytest",
    "hypothesis": "python3-hypothesis",
}
NOT_KEYS = {"rclpy_lifecycle"}
# imports that no rosdep key on Jazzy installs, each with where it comes from instead
NO_KEY = {
    "ruckig": "PyPI only (requirements.txt): rosdep's python.yaml has no rule; ros-jazzy-ruckig has no Python bindings",
    "pink": "PyPI only, the optional eval extra (requirements-eval.txt, pip install .[eval]): cts_eval's baseline",
    "qpsolvers": "PyPI only, the optional eval extra (requirements-eval.txt): pink's QP front end",
}

# dependency types that put a key on the machine when the code runs (and when the tests run)
RUN_TYPES = {"depend", "exec_depend"}
TEST_TYPES = RUN_TYPES | {"test_depend"}
BUILD_TYPES = {"depend", "build_depend", "buildtool_depend"}


def declared(path: Path = ROOT / "package.xml") -> dict[str, list[str]]:
    """Each dependency type of package.xml -> its keys, in order (a key given twice is there twice)."""
    out: dict[str, list[str]] = {}
    for el in ET.parse(path).getroot():
        if el.tag.endswith("depend"):
            out.setdefault(el.tag, []).append(el.text.strip())
    return out


def keys_of(deps: dict[str, list[str]], types: set[str]) -> set[str]:
    return set().union(*(deps.get(t, []) for t in types))


def third_party_imports(path: Path) -> set[str]:
    """Top-level modules that a file imports (lazy imports in functions too), less the standard library, this
    package and the test tree's own helper modules (conftest, stack_run, ...)."""
    local = {p.stem for p in (ROOT / "test").rglob("*.py")} | {"cts_ros"}
    mods = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            mods |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0:
            mods.add(node.module.split(".")[0])
    return {m for m in mods if m not in sys.stdlib_module_names and m not in local and m != "__future__"}


def key_for(module: str) -> str | None:
    if module in MODULE_KEYS:
        return MODULE_KEYS[module]
    return module if KEY_SOURCES.get(module, "").startswith(DISTRO) else None


def test_every_key_has_a_source_and_every_source_is_declared():
    keys = keys_of(declared(), set(declared()))
    assert keys, "no dependencies parsed from package.xml"
    assert not keys - KEY_SOURCES.keys(), f"keys with no known rosdep source: {sorted(keys - KEY_SOURCES.keys())}"
    assert not KEY_SOURCES.keys() - keys, f"sources of keys not in package.xml: {sorted(KEY_SOURCES.keys() - keys)}"
    for key, source in KEY_SOURCES.items():
        assert SOURCE_FORMAT.match(source), (key, source)


def test_no_key_that_is_not_a_rosdep_key():
    keys = keys_of(declared(), set(declared()))
    assert not keys & NOT_KEYS, sorted(keys & NOT_KEYS)


def test_each_key_is_declared_once():
    """One dependency type per key (a key that runs the code is an exec_depend, not also a test_depend)."""
    seen: dict[str, str] = {}
    for typ, keys in declared().items():
        for key in keys:
            assert key not in seen, (key, seen.get(key), typ)
            seen[key] = typ


@pytest.mark.parametrize("launch_file", sorted((ROOT / "launch").glob("*.launch.py")), ids=lambda p: p.name)
def test_launch_file_imports_are_declared(launch_file):
    mods = third_party_imports(launch_file)
    assert {"launch", "ament_index_python"} <= mods, mods  # what a launch file is made of: the check must see them
    run = keys_of(declared(), RUN_TYPES)
    missing = {m for m in mods if key_for(m) not in run}
    assert not missing, f"{launch_file.name} imports modules with no exec_depend key: {sorted(missing)}"
    # their Node actions come from cts_ros.stack.launch_actions, which imports launch_ros
    assert "from cts_ros.stack import" in launch_file.read_text()
    assert "launch_ros" in third_party_imports(ROOT / "cts_ros" / "stack.py")
    assert {"launch", "launch_ros"} <= run


def _files(*patterns: str) -> list[Path]:
    return sorted(p for pat in patterns for p in ROOT.glob(pat))


@pytest.mark.parametrize(("patterns", "types"), [
    (("cts_ros/**/*.py", "launch/*.py"), RUN_TYPES),
    (("test/**/*.py",), TEST_TYPES),
    (("setup.py",), BUILD_TYPES),
], ids=["package", "tests", "setup"])
def test_every_import_has_a_key_of_the_right_type(patterns, types):
    files = _files(*patterns)
    assert files, patterns
    have = keys_of(declared(), types)
    missing = {}
    for f in files:
        for mod in third_party_imports(f):
            if key_for(mod) not in have and mod not in NO_KEY:
                missing.setdefault(mod, []).append(str(f.relative_to(ROOT)))
    assert not missing, f"imports with no key among {sorted(types)}: {missing}"


def test_the_checks_can_fail(tmp_path):
    """The checks above on a package.xml with a key of no source, and with rclpy_lifecycle."""
    text = (ROOT / "package.xml").read_text()
    bad = tmp_path / "package.xml"
    bad.write_text(text.replace("<exec_depend>rclpy</exec_depend>",
                                "<exec_depend>rclpy</exec_depend><exec_depend>rclpy_lifecycle</exec_depend>"
                                "<exec_depend>python3-not-a-key</exec_depend>"))
    keys = keys_of(declared(bad), RUN_TYPES)
    assert {"rclpy_lifecycle", "python3-not-a-key"} <= keys - KEY_SOURCES.keys()
    assert keys & NOT_KEYS == {"rclpy_lifecycle"}
    (tmp_path / "m.py").write_text("import os\nimport rosbags.rosbag2\nfrom sensor_msgs.msg import JointState\n"
                                   "def f():\n    import scipy\n")
    assert third_party_imports(tmp_path / "m.py") == {"rosbags", "sensor_msgs", "scipy"}
    assert [key_for(m) for m in ("rosbags", "sensor_msgs", "scipy")] == ["python3-rosbags-pip", "sensor_msgs", None]
