"""Live parameters (issue 10, item 3) through the parameter services, from a client node over DDS.

The controller (with an ideal arm) and the WAM driver (simulate: true) run as processes; this test's node calls
their ~/set_parameters, ~/get_parameters and ~/describe_parameters services (rclpy's AsyncParameterClient). A change
that applies is then seen in get_parameters and in the node's diagnostics or behaviour; a bad value is refused with
the validator's reason and the old value kept; a read-only parameter is refused by rclpy. No test asserts a rate.
"""
from __future__ import annotations

import time

import numpy as np
import pytest
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient

from test_controller_node import (MAX_VEL, RATE, START_TIMEOUT, Probe, Proc, node_env, quat_xyzw, wait_matched,
                                  write_params)
from cts_ros.core.model import load_robot
from cts_ros.names import DRIVER_STATUS

CALL_TIMEOUT = 30.0


def _done(probe: Probe, fut, what: str):
    probe.wait(fut.done, CALL_TIMEOUT, what)
    return fut.result()


class Params:
    """A node's parameter services, called from the probe's node."""

    def __init__(self, probe: Probe, node: str) -> None:
        self.probe = probe
        self.client = AsyncParameterClient(probe.node, node)
        assert self.client.wait_for_services(timeout_sec=START_TIMEOUT), f"{node}'s parameter services"

    def set(self, **values):
        """Set one at a time (as ros2 param set): [(successful, reason)]."""
        res = _done(self.probe, self.client.set_parameters([Parameter(k, value=v) for k, v in values.items()]),
                    f"set {values}")
        return [(r.successful, r.reason) for r in res.results]

    def get(self, *names):
        res = _done(self.probe, self.client.get_parameters(list(names)), f"get {names}")
        return [Parameter.from_parameter_msg(_msg(n, v)).value for n, v in zip(names, res.values)]

    def describe(self, *names):
        return _done(self.probe, self.client.describe_parameters(list(names)), f"describe {names}").descriptors


def _msg(name, value):
    from rcl_interfaces.msg import Parameter as ParameterMsg

    return ParameterMsg(name=name, value=value)


@pytest.fixture(scope="module")
def controller(request, tmp_path_factory):
    """A controller (one sphere obstacle with its pose) and an ideal arm; the probe's parameter client."""
    env = node_env(request)
    tmp = tmp_path_factory.mktemp("live_controller")
    mp = pytest.MonkeyPatch()  # this process's DDS environment, for the module's probe (undone at teardown)
    mp.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    mp.setenv("ROS_DOMAIN_ID", env["ROS_DOMAIN_ID"])
    q0 = [0.0, 0.6, 0.0, 1.8, 0.0, 0.3, 0.0]
    # rate_hz as an integer, as a params file may give it: the descriptors keep it working
    params = write_params(tmp / "c.yaml", rate_hz=int(RATE), max_joint_velocity=MAX_VEL, state_timeout=0.5,
                          max_tracking_error=0.6, task_speed=0.2, lookahead="paper", lookahead_steps=200,
                          obstacle_shapes=["{shape: sphere, radius: 0.05, position: [0.9, 0.9, 0.0]}"],
                          loop_priority=0)
    ctl = Proc(env, "controller", ["--params-file", str(params)], tmp / "controller.log")
    probe = Probe(env)
    wait_matched(probe, ctl)
    arm = Proc(env, "ideal_arm", ["-p", "initial_positions:=" + str(q0)], tmp / "arm.log")
    probe.wait(lambda: probe.diag().get("state") == "idle", START_TIMEOUT, "controller idle", ctl)
    yield probe, ctl, Params(probe, "/controller")
    probe.close()
    ctl.stop()
    arm.stop()
    mp.undo()


def _fresh(probe: Probe, ctl: Proc, key: str, value) -> dict:
    probe.wait(lambda: probe.diag().get(key) == value, 60.0, f"status {key} = {value}", ctl)
    return probe.diag()


def test_controller_descriptors(controller):
    probe, ctl, p = controller
    rate, delta, k, names = p.describe("rate_hz", "delta", "k", "joint_names")
    assert rate.read_only and rate.description and rate.floating_point_range[0].to_value == 5000.0
    assert not delta.read_only and delta.floating_point_range[0].to_value == 1.0
    assert "null-space" in k.description and not k.read_only
    assert names.read_only and names.dynamic_typing
    assert p.get("rate_hz") == [RATE]  # the params file's integer, as a double


def test_controller_change_applied_at_once(controller):
    probe, ctl, p = controller
    (ok, why), = p.set(max_tracking_error=0.4)
    assert ok and "at once" in why, why
    assert p.get("max_tracking_error") == [0.4]
    _fresh(probe, ctl, "max_tracking_error", 0.4)
    (ok, why), = p.set(stop_clearance=0.01)
    assert ok and "at once" in why, why
    assert p.get("stop_clearance") == [0.01]


def test_controller_bad_value_refused_with_the_validators_reason(controller):
    probe, ctl, p = controller
    before = p.get("max_tracking_error")
    # one step of the fastest joint is MAX_VEL / RATE = 0.002 rad: from_params' cross-parameter check
    (ok, why), = p.set(max_tracking_error=0.001)
    assert not ok and "max_tracking_error must be > one step" in why, why
    assert p.get("max_tracking_error") == before
    assert probe.wait_fresh_diag()["max_tracking_error"] == before[0]
    (ok, why), = p.set(stop_clearance=-1.0)  # within no range rclpy knows of: [0, inf)
    assert not ok and "stop_clearance" in why, why
    (ok, why), = p.set(method="magic")
    assert not ok and "method must be one of" in why, why
    assert p.get("method") == ["cts"]
    (ok, why), = p.set(k="fast")  # a string for a double: rclpy's type check
    assert not ok and "type" in why.lower(), why


def test_controller_read_only_refused(controller):
    probe, ctl, p = controller
    for name, value in (("rate_hz", 250.0), ("robot", "planar4"), ("decision_worker", "thread")):
        (ok, why), = p.set(**{name: value})
        assert not ok and "read-only" in why, (name, why)
    assert p.get("rate_hz", "robot") == [RATE, "wam7"]
    (ok, why), = p.set(use_sim_time=True)  # ROS's own parameter: the clock is chosen at start-up
    assert not ok and "restart" in why, why
    assert probe.wait_fresh_diag()["rate_hz"] == RATE


def test_controller_cts_knobs_apply_from_the_next_task(controller):
    probe, ctl, p = controller
    probe.wait_state(("idle", "done"), 60.0, ctl)
    (ok, why), = p.set(method="gradient_projection")
    assert ok and "next task" in why, why
    (ok, why), = p.set(k=0.02)
    assert ok and "next task" in why, why
    assert p.get("method", "k") == ["gradient_projection", 0.02]
    assert probe.wait_fresh_diag()["method"] == "cts"  # no task since: still the old one
    accepted = int(probe.diag()["goals_accepted"])
    robot = load_robot("wam7")
    tip = robot.tip_pose(probe.commands()[-1])
    probe.send_goal(tip.translation + np.array([0.0, 0.0, -0.05]), quat_xyzw(tip.rotation))
    probe.wait(lambda: int(probe.diag().get("goals_accepted", 0)) > accepted, 60.0, "the goal accepted", ctl)
    d = _fresh(probe, ctl, "method", "gradient_projection")
    d = probe.wait_state(("done",), 120.0, ctl)
    assert d["goal_reached"] is True, d
    assert int(d["decisions"]) == 0  # the baseline needs no Algorithm 2 decisions


# --- the WAM driver -------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def driver(request, tmp_path_factory):
    env = node_env(request)
    tmp = tmp_path_factory.mktemp("live_driver")
    mp = pytest.MonkeyPatch()  # this process's DDS environment, for the module's probe (undone at teardown)
    mp.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    mp.setenv("ROS_DOMAIN_ID", env["ROS_DOMAIN_ID"])
    drv = Proc(env, "wam_driver", ["-p", "simulate:=true", "-p", "wake_wait:=0.3", "-p", "sim_activate_delay:=0.3",
                                   "-p", "sim_heartbeat_timeout:=2.0", "-p", "diagnostics_rate:=5"],
               tmp / "driver.log")
    probe = Probe(env)
    diags: list[dict] = []
    from diagnostic_msgs.msg import DiagnosticArray

    def on_diag(msg):
        for st in msg.status:
            if st.name == DRIVER_STATUS:
                diags.append({kv.key: kv.value for kv in st.values})
    probe.node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 10)
    change = probe.node.create_client(ChangeState, "/wam_driver/change_state")
    params = Params(probe, "/wam_driver")
    probe.wait(lambda: bool(diags) and diags[-1].get("state") == "RUNNING", START_TIMEOUT, "driver running", drv)
    yield probe, drv, params, diags, change
    probe.close()
    drv.stop()
    mp.undo()


def _transition(probe, change, tid):
    assert change.wait_for_service(timeout_sec=CALL_TIMEOUT)
    res = _done(probe, change.call_async(ChangeState.Request(transition=Transition(id=tid))), f"transition {tid}")
    assert res.success, tid


def _wait_diag(probe, diags, drv, pred, what):
    n = len(diags)
    probe.wait(lambda: len(diags) > n and pred(diags[-1]), 120.0, what, drv)
    return diags[-1]


def test_driver_live_parameters(driver):
    probe, drv, p, diags, change = driver
    kp0 = p.get("kp")[0]
    # gravity compensation: at any time, at once
    (ok, why), = p.set(gravity_compensation=False)
    assert ok and "at once" in why, why
    _wait_diag(probe, diags, drv, lambda d: d.get("gravity_compensation") == "False", "gravity off in diagnostics")
    (ok, why), = p.set(gravity_compensation=True)
    assert ok
    _wait_diag(probe, diags, drv, lambda d: d.get("gravity_compensation") == "True", "gravity on again")
    # gains and limits: refused while active
    (ok, why), = p.set(kp=[1.0] * 7)
    assert not ok and "active" in why, why
    assert p.get("kp") == [kp0]
    # read-only: refused by rclpy
    (ok, why), = p.set(rate_hz=250.0)
    assert not ok and "read-only" in why, why
    # inactive: accepted, used at the next configure
    _transition(probe, change, Transition.TRANSITION_DEACTIVATE)
    (ok, why), = p.set(max_joint_step=0.1)
    assert ok and "configure" in why, why
    (ok, why), = p.set(kp=[-1.0] * 7)  # DriverConfig.validate's reason
    assert not ok and "kp must be >= 0" in why, why
    (ok, why), = p.set(velocity_limits=[0.5] * 3)
    assert not ok and "velocity_limits" in why, why
    assert p.get("max_joint_step", "kp") == [0.1, kp0]
    # activated again without a configure: still the configured value, and diagnostics say what is pending (a
    # simulated arm's clock, and so its diagnostics, stand still while inactive)
    _transition(probe, change, Transition.TRANSITION_ACTIVATE)
    d = _wait_diag(probe, diags, drv, lambda d: d.get("state") == "RUNNING", "running")
    assert d["parameters_pending"] == "max_joint_step" and d["max_joint_step"] == "0.25", d
    _transition(probe, change, Transition.TRANSITION_DEACTIVATE)
    _transition(probe, change, Transition.TRANSITION_CLEANUP)
    _transition(probe, change, Transition.TRANSITION_CONFIGURE)
    _transition(probe, change, Transition.TRANSITION_ACTIVATE)
    d = _wait_diag(probe, diags, drv, lambda d: d.get("state") == "RUNNING", "running again")
    assert d["parameters_pending"] == "", d
    assert d["max_joint_step"] == "0.1", d
    time.sleep(0.1)
    assert drv.alive()
