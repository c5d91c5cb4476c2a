"""Joint moves through real processes over DDS (issue 10, item 2): the controller and an ideal arm; this test's
probe calls ~/go_home, sends ~/joint_goal and reads the commands and ~/status.

A move must arrive (the last command is the target exactly, `done` with goal_reached, motion and progress in the
status), keep every step within max_joint_velocity / rate_hz, and a move whose path would collide with the
current obstacles is refused with the reason while the arm holds. No test asserts a rate or a duration.
"""
from __future__ import annotations

import numpy as np
import pytest
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from test_controller_node import (MAX_VEL, RATE, START_TIMEOUT, WAM, Probe, Proc, assert_safe, node_env,
                                  wait_matched, write_params)
from cts_ros.core.model import load_robot

Q0 = [0.0, 0.6, 0.0, 1.8, 0.0, 0.3, 0.0]
HOME = [0.5, 0.3, 0.0, 1.5, 0.0, 0.3, 0.0]
TARGET = [-0.5, 0.6, 0.2, 1.8, 0.0, 0.3, 0.5]
MOVE_TIMEOUT = 120.0
FAR = ((0.9, 0.9, 0.0), (0.0, 0.0, 0.0, 1.0))  # the sphere's pose: clear of every move here


@pytest.fixture(scope="module")
def pair(request, tmp_path_factory):
    """A controller (one sphere obstacle with its pose, home_position HOME) and an ideal arm at Q0."""
    env = node_env(request)
    tmp = tmp_path_factory.mktemp("moves")
    mp = pytest.MonkeyPatch()
    mp.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    mp.setenv("ROS_DOMAIN_ID", env["ROS_DOMAIN_ID"])
    params = write_params(tmp / "c.yaml", rate_hz=RATE, max_joint_velocity=MAX_VEL, state_timeout=0.5,
                          max_tracking_error=0.6, loop_priority=0, home_position=HOME,
                          max_joint_acceleration=1.0, max_joint_jerk=5.0,
                          obstacle_shapes=["{shape: sphere, radius: 0.05, position: [0.9, 0.9, 0.0]}"])
    ctl = Proc(env, "controller", ["--params-file", str(params)], tmp / "controller.log")
    probe = Probe(env)
    wait_matched(probe, ctl)
    arm = Proc(env, "ideal_arm", ["-p", "initial_positions:=" + str(Q0)], tmp / "arm.log")
    probe.wait(lambda: probe.diag().get("state") == "idle" and len(probe.cmds) > 0, START_TIMEOUT,
               "controller idle with commands", ctl)
    home = probe.node.create_client(Trigger, "/controller/go_home")
    joint_goal = probe.node.create_publisher(JointState, "/controller/joint_goal",
                                             QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
    assert home.wait_for_service(timeout_sec=START_TIMEOUT)
    probe.wait(lambda: joint_goal.get_subscription_count() > 0, START_TIMEOUT, "joint_goal matched", ctl)
    yield probe, ctl, home, joint_goal
    probe.close()
    ctl.stop()
    arm.stop()
    mp.undo()


def _go_home(probe: Probe, client, ctl: Proc) -> Trigger.Response:
    fut = client.call_async(Trigger.Request())
    probe.wait(fut.done, 60.0, "go_home response", ctl)
    return fut.result()


def _send(pub, names, positions) -> None:
    msg = JointState()
    msg.name, msg.position = list(names), [float(x) for x in positions]
    pub.publish(msg)


def _arrive(probe: Probe, ctl: Proc, motion: str, target) -> list[dict]:
    """Wait for the move to end; the diagnostics seen meanwhile."""
    seen: list[dict] = []

    def ended() -> bool:
        d = probe.diag()
        if d.get("motion") == motion:
            seen.append(d)
        return d.get("motion") == motion and d.get("state") in ("done", "no_solution", "fault")

    probe.wait(ended, MOVE_TIMEOUT, f"{motion} to end", ctl)
    d = probe.diag()
    assert (d["state"], d["goal_reached"], d["progress"]) == ("done", True, 1.0), d
    assert d["phase"] == "move" and motion in d["reason"]
    probe.wait(lambda: np.array_equal(probe.commands()[-1], np.asarray(target)), 30.0, "the target command", ctl)
    return seen


def test_go_home_then_a_joint_goal_arrive_with_status_and_safe_steps(pair):
    probe, ctl, home, joint_goal = pair
    res = _go_home(probe, home, ctl)
    assert res.success and res.message.startswith("go_home: moving"), res.message
    seen = _arrive(probe, ctl, "go_home", HOME)
    assert any(d["state"] == "tracking" and 0.0 < float(d["progress"]) < 1.0 for d in seen), seen
    # a joint goal by name, in another order than joint_names
    _send(joint_goal, list(reversed(WAM)), list(reversed(TARGET)))
    _arrive(probe, ctl, "joint_goal", TARGET)
    cmds = probe.commands()
    assert_safe(cmds, load_robot("wam7"), MAX_VEL / RATE, first=np.array(Q0))
    # jerk-limited from rest: no velocity step anywhere (the step changes by at most a dt^2 per tick)
    d2 = np.abs(np.diff(cmds, n=2, axis=0))
    assert d2.max() <= 1.0 / RATE ** 2 + 1e-12


def test_a_move_that_would_collide_is_refused_with_the_reason_and_the_arm_holds(pair):
    probe, ctl, home, joint_goal = pair
    probe.wait_state(("idle", "done"), 60.0, ctl)
    robot = load_robot("wam7")
    # the sphere moved to where the tip would be at home
    probe.send_obstacles([(robot.tip_pose(np.array(HOME)).translation, (0.0, 0.0, 0.0, 1.0))])
    probe.wait(lambda: probe.diag().get("obstacle_version") not in (None, 0), 30.0, "new obstacles", ctl)
    n = len(probe.cmds)
    res = _go_home(probe, home, ctl)
    assert not res.success and "would come within" in res.message and "go_home refused" in res.message, res.message
    assert probe.diag()["state"] in ("idle", "done")
    _send(joint_goal, WAM, HOME)
    probe.wait(lambda: probe.diag().get("goal_rejection", "").startswith("joint_goal: the path would come within"),
               30.0, "the joint goal's refusal", ctl)
    probe.wait(lambda: len(probe.cmds) > n + 200, 30.0, "commands while refused", ctl)
    held = probe.commands()[n - 1:]
    assert np.all(held == held[0]), "the arm moved on a refused move"
    # clear again: the same move is accepted
    probe.send_obstacles([FAR])
    probe.wait(lambda: _go_home(probe, home, ctl).success, 60.0, "go_home accepted once clear", ctl)
    _arrive(probe, ctl, "go_home", HOME)


@pytest.mark.parametrize("names, positions, why", [
    (WAM[:6], [0.0] * 6, "missing joint(s) ['wam_j7']"),
    ([*WAM[:6], "elbow"], [0.0] * 7, "unknown joint name(s) ['elbow']"),
    (WAM, [0.0, float("nan"), 0.0, 1.0, 0.0, 0.0, 0.0], "non-finite target"),
    (WAM, [0.0, 0.0, 0.0, 3.5, 0.0, 0.0, 0.0], "outside the joint limits"),
])
def test_a_bad_joint_goal_is_refused_with_the_reason(pair, names, positions, why):
    probe, ctl, _, joint_goal = pair
    probe.wait_state(("idle", "done"), 60.0, ctl)
    rejected = int(probe.wait_fresh_diag()["rejected_goals"])
    _send(joint_goal, names, positions)
    probe.wait(lambda: int(probe.diag().get("rejected_goals", 0)) > rejected, 30.0, "the refusal", ctl)
    d = probe.diag()
    assert d["goal_rejection"].startswith("joint_goal:") and why in d["goal_rejection"], d["goal_rejection"]
    assert d["state"] in ("idle", "done")
