"""The controller's outputs for other ROS software, through real processes over DDS: goals and obstacles in other
frames of the URDF, ~/tip_pose, robot_description, the goal lifecycle on ~/status and ~/goal_status, the health on
/diagnostics, and command_out_type joint_trajectory. Fixtures and the probe are test_controller_node's."""
from __future__ import annotations

import threading

import numpy as np
import pinocchio as pin
import pytest
from geometry_msgs.msg import PoseStamped
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory

from test_controller_node import (MAX_VEL, RATE, START_TIMEOUT, TASK_TIMEOUT, WAM, Probe, Proc, latched_qos,
                                  node_env, quat_xyzw, ros, share_dir, wait_matched, write_params)  # noqa: F401
from cts_ros.core.model import load_robot

Q0 = [0.0, 0.6, 0.0, 1.8, 0.0, 0.3, 0.0]
SHOULDER = 0.346  # m: wam_shoulder (libbarrett's base) above wam_base (the mounting plate)


@pytest.fixture(scope="module")
def pair(request, tmp_path_factory):
    """A controller (one sphere obstacle, far away) and an ideal arm at Q0; the probe also takes ~/tip_pose."""
    env = node_env(request)
    tmp = tmp_path_factory.mktemp("outputs_pair")
    mp = pytest.MonkeyPatch()
    mp.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    mp.setenv("ROS_DOMAIN_ID", env["ROS_DOMAIN_ID"])
    params = write_params(tmp / "c.yaml", rate_hz=RATE, max_joint_velocity=MAX_VEL, state_timeout=0.5,
                          max_tracking_error=0.6, obstacle_shapes=["{shape: sphere, radius: 0.05}"],
                          task_speed=0.2, lookahead="paper", lookahead_steps=200)
    ctl = Proc(env, "controller", ["--params-file", str(params)], tmp / "controller.log")
    probe = Probe(env)
    tips: list[PoseStamped] = []
    lock = threading.Lock()

    def on_tip(m):
        with lock:
            tips.append(m)
    probe.node.create_subscription(PoseStamped, "/controller/tip_pose", on_tip,
                                   QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
    wait_matched(probe, ctl)
    arm = Proc(env, "ideal_arm", ["-p", "initial_positions:=" + str(Q0)], tmp / "arm.log")
    probe.wait(lambda: probe.diag().get("state") == "idle" and len(probe.cmds) > 0, START_TIMEOUT,
               "controller idle with commands", ctl)
    # the tests read the measured arm here (discovery of the arm's process may lag the controller's on a loaded host)
    probe.wait(lambda: len(probe.states) > 0, START_TIMEOUT, "joint_states at the probe", ctl)
    # the sphere far from the arm (goals are refused until the obstacles are known)
    probe.send_obstacles([((1.5, 1.5, 0.0), (0.0, 0.0, 0.0, 1.0))])
    probe.wait(lambda: probe.diag().get("obstacle_version") == 1, 30.0, "obstacles applied", ctl)
    yield env, probe, ctl, (tips, lock)
    probe.close()
    ctl.stop()
    arm.stop()
    mp.undo()


def _send_goal(probe: Probe, p, q, frame: str, stamp_s: int) -> None:
    msg = PoseStamped()
    msg.header.frame_id = frame
    msg.header.stamp.sec = stamp_s  # the stamp that finds this goal in the lifecycle
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (float(v) for v in p)
    o = msg.pose.orientation
    o.x, o.y, o.z, o.w = (float(v) for v in q)
    probe.goal.publish(msg)


def _goal(probe: Probe, stamp_s: int) -> dict | None:
    for g in reversed(probe.diag().get("goals") or []):
        if g["stamp"] == float(stamp_s):
            return g
    return None


def _wait_goal_end(probe: Probe, ctl: Proc, stamp_s: int) -> dict:
    probe.wait(lambda: (_goal(probe, stamp_s) or {}).get("status") in ("succeeded", "aborted", "canceled",
                                                                        "rejected"),
               TASK_TIMEOUT, f"the end of goal {stamp_s}", ctl)
    return _goal(probe, stamp_s)


def _measured_tip(probe: Probe, robot) -> pin.SE3:
    with probe.lock:
        names, q = probe.states[-1][1], probe.states[-1][2]
    return robot.tip_pose(np.array([q[names.index(j)] for j in WAM]))


def test_robot_description_is_latched_with_visuals(pair):
    env, probe, ctl, _ = pair
    got: list[str] = []
    probe.node.create_subscription(String, "/robot_description", lambda m: got.append(m.data), latched_qos())
    probe.wait(lambda: bool(got), 30.0, "robot_description (a late subscriber)", ctl)
    assert got[0] == (share_dir(env) / "urdf" / "wam7.urdf").read_text()
    assert got[0].count("<visual") == 27 and 'robot name="wam7"' in got[0]


def test_tip_pose_is_the_measured_tip_stamped_with_its_state(pair):
    env, probe, ctl, (tips, lock) = pair
    robot = load_robot("wam7")
    probe.wait(lambda: len(tips) >= 5, 30.0, "tip poses", ctl)

    found: list = []

    def matched() -> bool:
        """The newest tip pose and the joint state received here that carries its stamp, once there is one."""
        with lock:
            tip = tips[-1]
        t = tip.header.stamp.sec + 1e-9 * tip.header.stamp.nanosec
        with probe.lock:
            match = [(n, q) for (_, n, q), s in zip(probe.states, probe.state_stamps) if abs(s - t) < 1e-9]
        if match:
            found.append((tip, match[-1]))
        return bool(match)
    probe.wait(matched, 30.0, "a tip pose stamped like a joint state received here", ctl)
    tip, (names, q) = found[-1]
    assert tip.header.frame_id == "wam_base"
    want = robot.tip_pose(np.array([q[names.index(j)] for j in WAM]))
    p, o = tip.pose.position, tip.pose.orientation
    assert np.allclose([p.x, p.y, p.z], want.translation, atol=1e-9)
    assert abs(abs(np.dot([o.x, o.y, o.z, o.w], quat_xyzw(want.rotation))) - 1.0) < 1e-9


def test_a_goal_in_wam_shoulder_is_reached_0346_m_up_in_the_base_frame(pair):
    """A wam_node user's pose is in libbarrett's base frame (wam_shoulder): the controller takes it as such and
    reports the goal's lifecycle by its stamp on ~/status and ~/goal_status."""
    env, probe, ctl, _ = pair
    robot = load_robot("wam7")
    tip = _measured_tip(probe, robot)
    target = tip.translation + np.array([0.03, 0.02, -0.02])
    _send_goal(probe, target - np.array([0.0, 0.0, SHOULDER]), quat_xyzw(tip.rotation), "wam_shoulder", 101)
    g = _wait_goal_end(probe, ctl, 101)
    assert g["status"] == "succeeded" and g["code"] == 4 and g["source"] == "goal_pose", g
    assert np.linalg.norm(_measured_tip(probe, robot).translation - target) < 0.01
    probe.wait(lambda: probe.goal_status is not None and any(
        s.goal_info.stamp.sec == 101 and s.status == 4 for s in probe.goal_status.status_list), 30.0,
        "goal_status: succeeded", ctl)
    st = next(s for s in probe.goal_status.status_list if s.goal_info.stamp.sec == 101)
    assert bytes(st.goal_info.goal_id.uuid).hex() == g["id"]


def test_a_goal_in_the_tool_frame_moves_along_the_tool(pair):
    env, probe, ctl, _ = pair
    robot = load_robot("wam7")
    tip = _measured_tip(probe, robot)
    target = tip.translation + 0.03 * tip.rotation[:, 2]  # 3 cm along the tool's z, from where it is measured
    _send_goal(probe, (0.0, 0.0, 0.03), (0.0, 0.0, 0.0, 1.0), "wam_tool", 102)
    g = _wait_goal_end(probe, ctl, 102)
    assert g["status"] == "succeeded", g
    assert np.linalg.norm(_measured_tip(probe, robot).translation - target) < 0.01


def test_a_goal_in_an_unknown_frame_is_rejected_with_the_reason(pair):
    env, probe, ctl, _ = pair
    _send_goal(probe, (0.5, 0.0, 0.5), (0.0, 0.0, 0.0, 1.0), "world", 103)
    g = _wait_goal_end(probe, ctl, 103)
    assert g["status"] == "rejected" and "'world' is not a frame of robot wam7's URDF" in g["reason"], g
    probe.wait(lambda: probe.goal_status is not None and any(
        s.goal_info.stamp.sec == 103 and s.status == 6 for s in probe.goal_status.status_list), 30.0,
        "goal_status: the rejection (aborted)", ctl)
    assert probe.wait_fresh_diag()["state"] in ("idle", "done")


def test_obstacles_in_wam_shoulder_are_placed_in_the_base_frame(pair):
    env, probe, ctl, _ = pair
    probe.send_obstacles([((1.2, -1.0, 0.1), (0.0, 0.0, 0.0, 1.0))], frame="wam_shoulder")
    probe.wait(lambda: probe.diag().get("obstacle_version") == 2, 30.0, "obstacles applied", ctl)

    def sphere_at():
        m = probe.markers
        obs = [x for x in (m.markers if m else []) if x.ns == "obstacles"]
        return None if not obs else (obs[0].pose.position.x, obs[0].pose.position.y, obs[0].pose.position.z)
    probe.wait(lambda: sphere_at() is not None and abs(sphere_at()[2] - (0.1 + SHOULDER)) < 1e-9, 30.0,
               "the sphere's marker in wam_base", ctl)
    assert np.allclose(sphere_at(), (1.2, -1.0, 0.1 + SHOULDER))
    before = probe.diag()["rejected_obstacles"]
    probe.send_obstacles([((1.2, -1.0, 0.1), (0.0, 0.0, 0.0, 1.0))], frame="map")
    probe.wait(lambda: probe.diag().get("rejected_obstacles", 0) > before, 30.0, "the unknown frame refused", ctl)
    assert probe.diag()["obstacle_version"] == 2


def test_diagnostics_keep_to_health(pair):
    env, probe, ctl, _ = pair
    probe.wait(lambda: len(probe.health) >= 2, 30.0, "two health messages", ctl)
    level, message, values = probe.health[-1]
    # OK, or WARN for what a loaded host does to the loop (never a rate assertion): never ERROR while idle
    assert (level, message.startswith("ok")) in ((0, True), (1, False)), (level, message)
    assert level == 0 or "control loop late" in message, message
    assert {"overruns", "state_age_ms", "rate_hz", "tracking_error"} <= set(values)
    assert not {"hstar", "gamma_h", "task_step", "goal"} & set(values)  # task figures are ~/status's
    # the machine-readable status carries them, typed
    d = probe.wait_fresh_diag()
    assert isinstance(d["ticks"], int) and d["mode"] == d["state"] and isinstance(d["goal_reached"], bool)


def test_command_out_type_joint_trajectory(ros):  # noqa: F811 - the fixture imported above
    """Each command as a one-point JointTrajectory (positions, velocities = the step / period, one period ahead)
    on joint_trajectory, and nothing on joint_commands. The arm starts at the WAM home pose (J4 0.03 rad past its
    limit), so the commands bringing J4 in show the velocities."""
    env, probe, start, tmp = ros
    got: list[JointTrajectory] = []
    lock = threading.Lock()

    def on_traj(m):
        with lock:
            got.append(m)
    sub = probe.node.create_subscription(JointTrajectory, "/joint_trajectory", on_traj,
                                         QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE))
    params = write_params(tmp / "c.yaml", rate_hz=RATE, state_timeout=0.5, obstacle_shapes=[],
                          command_out_type="joint_trajectory")
    ctl = start("controller", "--params-file", str(params))
    probe.wait(lambda: probe.diag().get("state") == "waiting_for_state" and sub.get_publisher_count() > 0,
               START_TIMEOUT, "joint_trajectory matched", ctl)
    home = [0.0, -2.0, 0.0, 3.13, 0.0, 0.0, 0.0]
    start("ideal_arm", "-p", f"initial_positions:={home}")
    n_in = int(np.ceil(0.03 / (MAX_VEL / RATE) - 1e-9))
    probe.wait(lambda: len(got) > n_in + 20, START_TIMEOUT, "trajectories", ctl)
    assert probe.node.count_publishers("/joint_commands") == 0 and not probe.cmds
    with lock:
        msgs = list(got)
    assert all(m.joint_names == WAM and len(m.points) == 1 for m in msgs)
    pt = msgs[0].points[0]
    assert pt.time_from_start.sec == 0 and pt.time_from_start.nanosec == int(1e9 / RATE)
    pos = np.array([m.points[0].positions for m in msgs])
    vel = np.array([m.points[0].velocities for m in msgs])
    assert np.array_equal(pos[0], home) and np.all(vel[0] == 0.0)
    assert np.allclose(vel[1:], np.diff(pos, axis=0) * RATE, atol=1e-9)
    assert vel[1:n_in, 3] == pytest.approx(-MAX_VEL) and np.all(pos[n_in:, 3] == 3.1)
