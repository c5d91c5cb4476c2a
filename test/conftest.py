"""Shared test fixtures: the colcon-installed package, `ros2 run`-style resolution, isolated DDS environments.

Every path comes from ROOT, the repository root of the code under test (this file's checkout), never from one
machine's layout. The `installed` fixture runs `colcon build` once per session (cheap when nothing changed) and
then checks that install/ holds this checkout's code and data, so a plain `pytest` never tests a stale copy.
"""
from __future__ import annotations

import collections
import fcntl
import itertools
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
INSTALL = ROOT / "install"
VENV_BIN = Path(sys.executable).parent

_domain_counter = itertools.count()
# ROS_DOMAIN_IDs handed out by new_domain_id are claimed host-wide with a lock file each (flock, released when this
# process exits or has handed out DOMAINS_HELD newer ones), so pytest sessions running at the same time on one host
# (other checkouts, other engineers) do not put their nodes into one domain
DOMAIN_LOCK_DIR = Path(tempfile.gettempdir()) / "cts_ros_test_domains"
DOMAINS_HELD = 4
_held_domains: collections.deque = collections.deque()


def colcon_build() -> None:
    colcon = VENV_BIN / "colcon"
    out = subprocess.run([str(colcon), "build", "--base-paths", str(ROOT), "--build-base", str(ROOT / "build"),
                          "--install-base", str(INSTALL)], cwd=ROOT, capture_output=True, text=True, timeout=900)
    if out.returncode != 0:
        raise RuntimeError(f"colcon build failed ({out.returncode}):\n{(out.stdout + out.stderr)[-4000:]}")


# what setup.py installs from the checkout: (source glob relative to ROOT, install directory relative to the
# package's prefix); python modules keep their path below cts_ros/, data files go flat into their directory
_INSTALLED_SOURCES = [
    ("cts_ros/**/*.py", None),
    ("package.xml", "share/cts_ros"),
    ("urdf/*.urdf", "share/cts_ros/urdf"),
    ("config/*.yaml", "share/cts_ros/config"),
    ("config/scenarios/*.yaml", "share/cts_ros/config/scenarios"),
    ("launch/*.py", "share/cts_ros/launch"),
]


def stale_install_files() -> list[tuple[Path, Path]]:
    """(source, installed copy) of each file of this checkout whose installed copy is missing or differs;
    empty: install/ holds this checkout's code and data."""
    prefix = INSTALL / "cts_ros"
    site = next((prefix / "lib").glob("python3*/site-packages"), prefix / "lib" / "python3" / "site-packages")
    stale = []
    for pattern, dest in _INSTALLED_SOURCES:
        for src in sorted(ROOT.glob(pattern)):
            if dest is None and not all((d / "__init__.py").is_file() for d in src.parents if ROOT in d.parents):
                continue  # not in a package: find_packages does not install it
            inst = site / src.relative_to(ROOT) if dest is None else prefix / dest / src.name
            if not inst.is_file() or inst.read_bytes() != src.read_bytes():
                stale.append((src, inst))
    return stale


def _drop_stale_copies(stale: list[tuple[Path, Path]]) -> None:
    """colcon (setuptools) copies a file only when the source is newer than the copy: a differing copy with a
    newer time stays. Remove it (and its build/ copy) so that the next build copies the source again."""
    for src, inst in stale:
        inst.unlink(missing_ok=True)
        if src.suffix == ".py":
            (ROOT / "build" / "cts_ros" / "build" / "lib" / src.relative_to(ROOT)).unlink(missing_ok=True)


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


def _claim_domain(domain: int) -> bool:
    try:
        if not DOMAIN_LOCK_DIR.is_dir():
            DOMAIN_LOCK_DIR.mkdir(exist_ok=True)
            DOMAIN_LOCK_DIR.chmod(0o1777)  # shared by every user of the host, as /tmp is
        # read-only: a lock file another user created can be locked too (flock needs no write access)
        fd = os.open(DOMAIN_LOCK_DIR / f"{domain}.lock", os.O_RDONLY | os.O_CREAT | os.O_CLOEXEC, 0o644)
    except OSError:
        return True  # no lock directory to share (permissions): unclaimed, as if free
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        return False
    _held_domains.append(fd)
    while len(_held_domains) > DOMAINS_HELD:
        os.close(_held_domains.popleft())
    return True


def new_domain_id() -> int:
    """A ROS_DOMAIN_ID of its own for each test, in 1..100 (on Linux only 0..101 are safe: higher ones' ports run
    into the ephemeral range). Not one another process on this host has claimed (see DOMAIN_LOCK_DIR); the search
    starts at a point spread by pid. If all are claimed, one is shared."""
    start = os.getpid() * 7 + next(_domain_counter)
    for k in range(100):
        domain = 1 + (start + k) % 100
        if _claim_domain(domain):
            return domain
    return 1 + start % 100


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
    """install/ built from this checkout: `colcon build` once per session, then checked to hold this checkout's
    code and data (file contents, not only timestamps). The build holds a lock, so pytest sessions started at
    the same time in one checkout do not build into the same directories at once."""
    lock_path = ROOT / "build" / ".pytest_colcon_build.lock"
    lock_path.parent.mkdir(parents=True, exist_ok=True)
    with open(lock_path, "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            colcon_build()
            stale = stale_install_files()
            if stale:  # a copy newer than its source, or a source edited during the build: once more
                _drop_stale_copies(stale)
                colcon_build()
                stale = stale_install_files()
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)
    if stale:
        pytest.fail(f"{INSTALL} does not hold this checkout's files after colcon build:\n  "
                    + "\n  ".join(f"{s.relative_to(ROOT)} -> {i}" for s, i in stale[:20]), pytrace=False)
    return INSTALL


@pytest.fixture
def isolated_ros_env(installed) -> dict:
    """A fresh environment for one test: its own ROS_DOMAIN_ID, discovery on localhost only."""
    return ros_env()


# Test tiers, by directory (test/<tier>/...). The tiers that start processes carry a marker, so that
# `pytest -m "not nodes and not stack"` runs only the in-process tiers (core, controller, wam, cli) in a minute or two.
TIER_MARKERS = {
    "nodes": "starts node processes and talks to them over DDS",
    "stack": "starts the whole stack (controller, driver, simulated arm, recorder) as processes",
    "vcan": "needs a real SocketCAN vcan0 bus (tools/vcan_vm.sh provides one)",
}


def pytest_configure(config) -> None:
    for name, what in TIER_MARKERS.items():
        config.addinivalue_line("markers", f"{name}: {what}")


def pytest_collection_modifyitems(config, items) -> None:
    test_dir = Path(__file__).resolve().parent
    for item in items:
        try:
            tier = Path(str(item.fspath)).resolve().relative_to(test_dir).parts[0]
        except ValueError:
            continue
        if tier in TIER_MARKERS:
            item.add_marker(getattr(pytest.mark, tier))
