"""Shared test fixtures: the colcon-installed package, `ros2 run`-style resolution, isolated DDS environments.

The README's test command runs `colcon build` before pytest; if install/ is missing, the `installed` fixture
builds it once.
"""
from __future__ import annotations

import itertools
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
INSTALL = ROOT / "install"
VENV_BIN = Path(sys.executable).parent

_domain_counter = itertools.count()


def colcon_build() -> None:
    colcon = VENV_BIN / "colcon"
    subprocess.run([str(colcon), "build", "--base-paths", str(ROOT), "--build-base", str(ROOT / "build"),
                    "--install-base", str(INSTALL)], cwd=ROOT, check=True, capture_output=True)


def installed_env(base: dict | None = None) -> dict:
    """Environment that `. install/setup.bash` would give: AMENT_PREFIX_PATH and PYTHONPATH of the install."""
    env = dict(os.environ if base is None else base)
    prefix = INSTALL / "cts_ros"
    site = next((prefix / "lib").glob("python3*/site-packages"))
    env["AMENT_PREFIX_PATH"] = os.pathsep.join(filter(None, [str(prefix), env.get("AMENT_PREFIX_PATH", "")]))
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(site), env.get("PYTHONPATH", "")]))
    env["PATH"] = os.pathsep.join([str(VENV_BIN), env.get("PATH", "")])
    return env


def resolve_executable(pkg: str, exe: str, env: dict) -> Path:
    """Exactly what `ros2 run PKG EXE` starts: <prefix of PKG in the ament index>/lib/PKG/EXE."""
    code = ("import sys; from ament_index_python.packages import get_package_prefix; "
            f"print(get_package_prefix('{pkg}'))")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    return Path(out.stdout.strip()) / "lib" / pkg / exe


def new_domain_id() -> int:
    """A ROS_DOMAIN_ID of its own for each test: spread by pid so concurrent pytest sessions do not collide."""
    return 1 + (os.getpid() * 7 + next(_domain_counter)) % 100


def ros_env(domain_id: int | None = None, base: dict | None = None) -> dict:
    env = installed_env(base)
    env["ROS_DOMAIN_ID"] = str(new_domain_id() if domain_id is None else domain_id)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.setdefault("RCUTILS_LOGGING_BUFFERED_STREAM", "1")
    env["PYTHONUNBUFFERED"] = "1"
    return env


def first_trigger(planner, q0):
    """Advance with task motion only until Algorithm 1's line 3 fires; return (t, state)."""
    st = planner.evaluate(q0)
    for t in range(planner.traj.steps):
        mo = planner.motion(st, t)
        if planner.self_motion_wanted(st, mo.gamma_h):
            return t, st
        st = planner.evaluate(st.q + mo.dq)
    raise AssertionError("never triggered")


@pytest.fixture(scope="session")
def installed() -> Path:
    if not (INSTALL / "cts_ros" / "share" / "ament_index").exists():
        colcon_build()
    return INSTALL


@pytest.fixture
def isolated_ros_env(installed) -> dict:
    """A fresh environment for one test: its own ROS_DOMAIN_ID, discovery on localhost only."""
    return ros_env()
