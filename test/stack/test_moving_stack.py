"""Avoidance while holding through the whole stack (issue 12): ``cts_demo wam_hold_pole`` runs controller +
wam_driver (simulated pucks) + ``obstacle_player`` (the pole at 30 Hz, its own process) on simulated time. With
``--set controller.hold_avoidance=true`` the holding arm gets out of the pole's way and the demo succeeds; without,
the pole comes within stop_clearance of the still arm and the controller holds (no_solution). The clearance is
computed here from the rosbag's joint_states against the pole poses the bag recorded, not taken from the demo."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import new_domain_id, ros_env
from stack_run import DemoOutput, read_bag
from cts_ros.names import OBSTACLES

RUN_TIMEOUT = 900  # s: a loaded machine is slow; no timing is asserted
SCENARIO = "wam_hold_pole"


def _poses(path: Path) -> tuple[np.ndarray, list[np.ndarray]]:
    """The recorded obstacles messages: (header stamps s, positions (k, 3))."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    ts, ps = [], []
    with Reader(path) as r:
        for conn, _, raw in r.messages():
            if conn.topic == OBSTACLES:
                m = store.deserialize_cdr(raw, conn.msgtype)
                ts.append(m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec)
                ps.append(np.array([[p.position.x, p.position.y, p.position.z] for p in m.poses], dtype=float))
    order = np.argsort(ts, kind="stable")
    return np.array(ts)[order], [ps[i] for i in order]


def _run(tmp_path: Path, *extra: str) -> tuple[int, str, dict, float, float]:
    """Run the demo; (exit status, output, bag, the least clearance of the measured arm to the recorded pole, the
    largest range of a measured joint once the pole moves: the player starts with the task, after the approach)."""
    from cts_ros.core.distance import DistanceField
    from cts_ros.core.scenario import load_scenario

    domain = new_domain_id()
    p = subprocess.Popen([sys.executable, "-m", "cts_ros.demo", SCENARIO, "--out", str(tmp_path / "out"),
                          "--domain-id", str(domain), "--timeout", str(RUN_TIMEOUT - 60), *extra],
                         env=ros_env(domain), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                         cwd=tmp_path)
    out = DemoOutput(p)
    try:
        rc = p.wait(timeout=RUN_TIMEOUT)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(timeout=30)
    text = out.text()
    bag = read_bag(tmp_path / "out" / "rosbag")
    t_obs, p_obs = _poses(tmp_path / "out" / "rosbag")
    assert len(t_obs) > 100, text  # the player's stream, tens of messages per simulated second
    sc = load_scenario(SCENARIO)
    field = DistanceField(sc.robot, sc.obstacles)
    names = list(sc.robot.joint_names)
    # the player publishes the pole at its first pose until the task starts (after the approach), then moves it
    moved = [t for t, ps in zip(t_obs, p_obs) if np.max(np.abs(ps - p_obs[0])) > 1e-6]
    t_move = moved[0] if moved else np.inf
    hmin = np.inf
    during = []
    for stamp, nm, pos in bag["joint_states"]:
        i = int(np.searchsorted(t_obs, stamp, side="right")) - 1
        if i < 0:
            continue
        q = pos[[nm.index(n) for n in names]]
        if stamp >= t_move:
            during.append(q)
        field.set_obstacle_poses(p_obs[i])
        hmin = min(hmin, field.hstar(q))
    swing = float(np.ptp(np.array(during), axis=0).max()) if during else 0.0
    return rc, text, bag, hmin, swing


@pytest.fixture(scope="module")
def hold_on(installed, tmp_path_factory):
    return _run(tmp_path_factory.mktemp("hold_on"), "--set", "controller.hold_avoidance=true")


def test_full_stack_holding_arm_gets_out_of_the_poles_way(hold_on):
    rc, text, bag, hmin, swing = hold_on
    assert rc == 0 and "success:              yes" in text, text
    assert hmin > 0.05, f"min clearance {hmin}"  # offline cts_sim: 0.0999 m
    last = bag["controller"][-1]
    assert last["state"] == "done" and last["goal_reached"] is True
    # the self motion shows in its periods and the elbow's swing: its periods are one tick each under the
    # threshold stop, so ~/status sampled at 10 Hz may never catch the state self_motion (it missed on a run)
    assert int(last["self_motion_periods"]) > 10
    assert swing > 0.1, f"largest joint range while the pole moved {swing} rad"


def test_full_stack_without_hold_avoidance_the_pole_reaches_the_still_arm(installed, tmp_path):
    rc, text, bag, hmin, swing = _run(tmp_path)
    assert rc != 0, text
    last = bag["controller"][-1]
    assert last["state"] == "no_solution" and "stop_clearance" in last["reason"], last
    assert hmin < 0.05  # what the test above asserts fails here
    assert int(last["self_motion_periods"]) == 0
    assert swing < 0.01  # the still arm: what the test above asserts fails here
