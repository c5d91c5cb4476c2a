"""The wam_driver node where it follows libbarrett and wam_node (issue 10, items 4 and 7), in this process.

The loop (the safety module's heartbeat) runs from configure, before activate; the fault-injection services exist
only with a simulated arm; ``~/pose`` is the tool pose in libbarrett's base frame, as wam_node's ``pose`` topic.
"""

import math
import time

import numpy as np
import pytest

from conftest import new_domain_id
from cts_ros.wam import arm
from cts_ros.wam.gravity import DH_A, DH_ALPHA, DH_D


class Driver:
    """A WamDriverNode in this process (its loop thread runs; its executor does not)."""

    def __init__(self, monkeypatch, **params):
        import rclpy

        from cts_ros.nodes.wam_driver import WamDriverNode

        monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        monkeypatch.setenv("ROS_DOMAIN_ID", str(new_domain_id()))
        params = {"wake_wait": "0.3", "sim_activate_delay": "0.2", "autostart": "false", **params}
        rclpy.init(args=["--ros-args"] + [x for k, v in params.items() for x in ("-p", f"{k}:={v}")])
        self.rclpy = rclpy
        self.node = WamDriverNode()

    def wait(self, cond, timeout=60.0, spin=None):
        t = time.monotonic()
        while not cond():
            assert time.monotonic() - t < timeout, "timed out"
            if hasattr(spin, "spin_once"):
                spin.spin_once(timeout_sec=0.02)         # an executor
            elif spin is not None:
                self.rclpy.spin_once(spin, timeout_sec=0.02)
            else:
                time.sleep(0.02)

    def close(self):
        n = self.node
        try:
            n.release()
            n.destroy_node()
        finally:
            self.rclpy.try_shutdown()


def _services(node):
    return {node.resolve_service_name(s.srv_name) for s in node.services}


@pytest.mark.parametrize("simulate", [True, False])
def test_fault_injection_services_only_with_a_simulated_arm(monkeypatch, simulate):
    params = {"simulate": "true"} if simulate else {"can_interface": "virtual", "can_channel": "nobody"}
    d = Driver(monkeypatch, **params)
    try:
        names = _services(d.node)
        assert "/wam_driver/hold" in names and "/wam_driver/release" in names
        sim = {"/wam_driver/sim/silence", "/wam_driver/sim/estop"}
        assert (sim <= names) if simulate else not (sim & names), names
    finally:
        d.close()


def test_heartbeat_runs_between_configure_and_activate(monkeypatch):
    from rclpy.lifecycle import TransitionCallbackReturn

    d = Driver(monkeypatch, simulate="true")
    try:
        n = d.node
        assert n.trigger_configure() == TransitionCallbackReturn.SUCCESS
        sim = n.sim
        r0 = sim.position_requests
        d.wait(lambda: sim.position_requests > r0 + 200)     # configured, inactive: the requests go on
        assert n.js_published == 0 and not n.core.running and sim.torque_frames == 0
        assert n.core.diagnostics()["state"] == "CONFIGURED"
        with sim.lock:
            assert sim.activate()                             # Shift+Activate before the driver is active
        d.wait(lambda: n.core.idled_uncontrolled > 0)
        assert all(p.props["MODE"] == 0 for p in sim.pucks.values())
        t_sim = n.sim_clock.now()
        d.wait(lambda: n.sim_clock.now() > t_sim + 0.5)       # 5 x the heartbeat timeout, simulated
        assert sim.safety.fields["HEARTBEAT"] == 1            # PEN_SAFE: no heartbeat fault on the pendant
        with sim.lock:
            sim.idle()                                        # Shift+Idle; the driver's activation, then the
        assert n.trigger_activate() == TransitionCallbackReturn.SUCCESS   # simulated Shift+Activate
        d.wait(lambda: n.core.active and n.js_published > 20)
        assert n.core.fault is None
        assert n.trigger_deactivate() == TransitionCallbackReturn.SUCCESS
        r1 = sim.position_requests
        d.wait(lambda: sim.position_requests > r1 + 100)     # deactivated: still the heartbeat
        assert not n.core.running and all(p.props["MODE"] == 0 for p in sim.pucks.values())
    finally:
        d.close()


def _dh_tool(q):
    """libbarrett's forward kinematics (§8.1 Spong DH, zero tool plate): the tool frame in its base."""
    m = np.eye(4)
    for a, al, dd, th in zip(DH_A, DH_ALPHA, DH_D, q):
        c, s, ca, sa = math.cos(th), math.sin(th), math.cos(al), math.sin(al)
        m = m @ np.array([[c, -s * ca, s * sa, a * c], [s, c * ca, -c * sa, a * s], [0, sa, ca, dd], [0, 0, 0, 1]])
    return m


def test_tool_pose_as_wam_nodes_pose_topic(monkeypatch):
    import pinocchio as pin
    from geometry_msgs.msg import PoseStamped
    from rclpy.lifecycle import TransitionCallbackReturn
    from sensor_msgs.msg import JointState

    d = Driver(monkeypatch, simulate="true", pose_rate="100")
    probe = None
    try:
        n = d.node
        assert n.trigger_configure() == TransitionCallbackReturn.SUCCESS
        assert n.trigger_activate() == TransitionCallbackReturn.SUCCESS
        probe = d.rclpy.create_node("pose_probe")
        poses, states = [], []
        probe.create_subscription(PoseStamped, "/wam_driver/pose", poses.append, 50)
        probe.create_subscription(JointState, "joint_states", states.append, 200)
        d.wait(lambda: n.core.active and len(poses) > 10 and len(states) > 10, spin=probe)
        p = poses[-1]
        assert p.header.frame_id == "wam_shoulder"
        # the joint state published with the same stamp: the pose is the DH tool pose of its positions
        js = next(s for s in reversed(states) if s.header.stamp == p.header.stamp)
        want = _dh_tool(js.position)
        got = [p.pose.position.x, p.pose.position.y, p.pose.position.z]
        assert np.allclose(got, want[:3, 3], atol=1e-6), (got, want[:3, 3].tolist(), list(js.position))
        o = p.pose.orientation
        rot = pin.Quaternion(o.w, o.x, o.y, o.z).toRotationMatrix()
        assert np.allclose(rot, want[:3, :3], atol=1e-6)   # the URDF's rounded DH values
        # about pose_rate: one pose every rate_hz / pose_rate fresh states
        assert n.poses_published == pytest.approx(n.js_published / 5, abs=2)
        assert js.name == list(arm.JOINT_NAMES)
    finally:
        if probe is not None:
            probe.destroy_node()
        d.close()


@pytest.mark.parametrize("fault", ["heartbeat", "torque"])
def test_safety_idle_mid_run_is_not_a_driver_fault_over_dds(monkeypatch, fault):
    # the README's promise, through the node: the safety module idles the arm; the driver stays RUNNING, joint states
    # keep coming over DDS, commands are rejected; Shift+Idle, Shift+Activate: it holds and takes commands again
    from rclpy.lifecycle import TransitionCallbackReturn
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    d = Driver(monkeypatch, simulate="true", sim_heartbeat_timeout="0.1")
    probe = None
    try:
        n = d.node
        assert n.trigger_configure() == TransitionCallbackReturn.SUCCESS
        assert n.trigger_activate() == TransitionCallbackReturn.SUCCESS
        probe = d.rclpy.create_node("idle_probe")
        from rclpy.executors import SingleThreadedExecutor

        ex = SingleThreadedExecutor()         # the probe and the driver node (its command subscription)
        ex.add_node(probe)
        ex.add_node(n)
        states = []
        probe.create_subscription(JointState, "joint_states", states.append, 500)
        pub = probe.create_publisher(Float64MultiArray, "joint_commands", 10)
        d.wait(lambda: n.core.active and len(states) > 20, spin=ex)
        sim = n.sim
        with sim.lock:
            if fault == "heartbeat":
                spec = sim.safety.spec
                timeout, spec.heartbeat_timeout = spec.heartbeat_timeout, 0.0   # the module stops hearing the host
                sim.advance_to(sim.t + 0.001)
                spec.heartbeat_timeout = timeout
            else:
                sim._fault("TORQUE")                   # the module's torque check tripped (§7.1)
            assert sim.safety.mode == 1
        d.wait(lambda: not n.core.active, spin=ex)
        rejected = n.core.rejected
        k = len(states)
        hold = list(np.clip(states[-1].position, arm.JOINT_LOWER, arm.JOINT_UPPER))
        for _ in range(10):
            pub.publish(Float64MultiArray(data=hold))
            ex.spin_once(timeout_sec=0.02)
        d.wait(lambda: n.core.rejected > rejected and len(states) > k + 100, spin=ex)
        diag = n.core.diagnostics()
        assert n.core.fault is None and diag["state"] == "RUNNING" and "Shift+Activate" in diag["last_rejection"]
        with sim.lock:
            sim.idle()
            assert sim.activate()
        d.wait(lambda: n.core.active, spin=ex)
        q = np.array(states[-1].position)
        t_sim = n.sim_clock.now()
        while n.sim_clock.now() < t_sim + 0.5:                 # half a simulated second of commands
            pub.publish(Float64MultiArray(data=hold))
            ex.spin_once(timeout_sec=0.01)
        assert n.core.fault is None and n.core.active
        # commands taken again: the arm went from where it was (it sagged while idle) to the commanded pose
        assert n.core.last_cmd_time is not None and n.core.last_cmd_time > t_sim
        assert np.max(np.abs(np.array(states[-1].position) - np.array(hold))) < 0.01, (q, hold)
    finally:
        if probe is not None:
            ex.remove_node(n)
            probe.destroy_node()
        d.close()
