"""The ``wam_driver`` node (simulate: true) over DDS, in a process of its own and in this one."""

import time

import numpy as np

from conftest import ROOT, new_domain_id
from cts_ros.names import DRIVER_STATUS, SAFETY_STATUS


# --------------------------------------------------------------------------- the ROS node

def _ros_env(offset):
    import os

    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_DOMAIN_ID"] = str(new_domain_id())     # 1..100: safe from ephemeral-port clashes
    # this checkout's code, wherever it is
    env["PYTHONPATH"] = str(ROOT) + (":" + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env["PYTHONUNBUFFERED"] = "1"
    return env


class NodeProcess:
    def __init__(self, params, offset):
        import subprocess
        import sys

        self.env = _ros_env(offset)
        args = [sys.executable, "-m", "cts_ros.nodes.wam_driver", "--ros-args"]
        for k, v in params.items():
            args += ["-p", f"{k}:={v}"]
        self.proc = subprocess.Popen(args, env=self.env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)

    def stop(self):
        import signal

        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(10)
            except Exception:  # noqa: BLE001
                self.proc.kill()
                self.proc.wait(5)
        return self.proc.stdout.read()


def _probe(env, body):
    """Run ``body(node, spin)`` in a child process with its own rclpy and the test's DDS domain."""
    import subprocess
    import sys
    import textwrap

    code = textwrap.dedent('''
        import json, sys, time
        import rclpy
        from rclpy.node import Node
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray
        from std_srvs.srv import Trigger
        from diagnostic_msgs.msg import DiagnosticArray
        from cts_ros import names
        rclpy.init()
        node = Node("wam_probe")
        js, diag = [], []
        node.create_subscription(JointState, names.JOINT_STATES, js.append, 50)
        node.create_subscription(DiagnosticArray, names.DIAGNOSTICS, diag.append, 10)
        pub = node.create_publisher(Float64MultiArray, names.JOINT_COMMANDS, 10)
        def spin(sec):
            t = time.time()
            while time.time() - t < sec:
                rclpy.spin_once(node, timeout_sec=0.02)
        out = {}
    ''') + textwrap.dedent(body) + '\nprint("RESULT " + json.dumps(out))\n'
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    line = [x for x in r.stdout.splitlines() if x.startswith("RESULT ")]
    assert line, r.stdout + r.stderr
    import json

    return json.loads(line[-1][7:])


def test_node_simulated_closed_loop():
    node = NodeProcess({"simulate": "true", "wake_wait": "0.3", "sim_activate_delay": "0.3",
                        "sim_heartbeat_timeout": "2.0"}, offset=1)
    try:
        out = _probe(node.env, '''
            t0 = time.time()
            while time.time() - t0 < 40 and not js:
                spin(0.1)
            spin(1.0)
            out["names"] = list(js[-1].name)
            q0 = list(js[-1].position)
            out["q0"] = q0
            # home rests on the stops, a hair past a limit where gravity pushes: clip into the driver's limits
            from cts_ros.wam import arm
            start = [float(min(max(q, l + 1e-3), h - 1e-3)) for q, l, h in zip(q0, arm.JOINT_LOWER, arm.JOINT_UPPER)]
            # ramp J1 by +0.2 rad over 1 s, at 100 Hz
            for k in range(1, 101):
                cmd = list(start); cmd[0] = start[0] + 0.2 * k / 100
                pub.publish(Float64MultiArray(data=cmd))
                spin(0.01)
            # hold it until the arm is there (simulated time: a slow host only takes longer)
            t1 = time.time()
            while time.time() - t1 < 120 and abs(js[-1].position[0] - cmd[0]) > 0.005:
                pub.publish(Float64MultiArray(data=cmd))
                spin(0.01)
            out["q_end"] = list(js[-1].position)
            out["effort"] = list(js[-1].effort)
            pub.publish(Float64MultiArray(data=[float("nan")] * 7))
            spin(0.2)
            def call(srv):
                cli = node.create_client(Trigger, srv)
                cli.wait_for_service(timeout_sec=5)
                fut = cli.call_async(Trigger.Request())
                t = time.time()
                while not fut.done() and time.time() - t < 5:
                    spin(0.05)
                return [fut.result().success, fut.result().message] if fut.done() else None
            out["hold"] = call("/wam_driver/hold")
            def driver_diag():
                return {kv.key: kv.value for s in diag[-1].status if s.name == names.DRIVER_STATUS for kv in s.values}
            def wait_diag(pred, timeout=120):
                # diagnostics come at 2 Hz of simulated time: wait for the one that shows it
                n0, t = len(diag), time.time()
                while time.time() - t < timeout and not (len(diag) > n0 and pred(driver_diag())):
                    spin(0.05)
            # latched: the commands are ignored until ~/release
            for k in range(20):
                pub.publish(Float64MultiArray(data=cmd))
                spin(0.02)
            wait_diag(lambda d: d.get("held") == "True" and int(d.get("commands_ignored_holding", 0)) > 0)
            out["diag_held"] = driver_diag()
            out["release"] = call("/wam_driver/release")
            for k in range(20):
                pub.publish(Float64MultiArray(data=cmd))
                spin(0.02)
            wait_diag(lambda d: d.get("held") == "False")
            st = {s.name: [int.from_bytes(s.level, "little") if isinstance(s.level, bytes) else int(s.level), s.message,
                           {kv.key: kv.value for kv in s.values}] for s in diag[-1].status}
            out["diag"] = st
        ''')
    finally:
        log = node.stop()
    assert out["names"] == [f"wam_j{i}" for i in range(1, 8)], log
    assert abs(out["q_end"][0] - out["q0"][0] - 0.2) < 0.02, (out["q0"], out["q_end"], out["diag"], log[-3000:])
    assert abs(out["effort"][1]) > 5.0                         # gravity on J2
    assert out["hold"][0] and "holding" in out["hold"][1]
    held = out["diag_held"]
    assert held["held"] == "True" and int(held["commands_ignored_holding"]) > 0, held
    assert out["release"][0] and "released" in out["release"][1], out["release"]
    assert "holding: command ignored" in log
    drv = out["diag"][DRIVER_STATUS]
    assert drv[1] == "RUNNING" and drv[2]["rejected_commands"] != "0"
    # after the release the same commands are accepted again: nothing more refused
    assert drv[2]["held"] == "False" and drv[2]["rejected_commands"] == held["rejected_commands"], (held, drv[2])
    assert out["diag"][SAFETY_STATUS][1] == "ACTIVE"
    assert "puck 7" in " ".join(out["diag"])
    assert "rejected" in log


def test_node_refuses_to_configure_with_a_nan_parameter():
    # simulate: true would configure and run; a NaN velocity_fault_factor would switch the over-velocity fault off
    node = NodeProcess({"simulate": "true", "wake_wait": "0.3", "velocity_fault_factor": ".nan"}, offset=3)
    try:
        node.proc.wait(60)
    finally:
        log = node.stop()
    assert node.proc.returncode == 1, log
    assert "bad parameter: velocity_fault_factor must be finite, got nan" in log, log
    assert "configure failed" in log


class InProcessNode:
    """The wam_driver node in this process (simulate: true), for what only its own objects show."""

    def __init__(self, monkeypatch, offset, **params):
        import rclpy
        from rclpy.lifecycle import TransitionCallbackReturn

        from cts_ros.nodes.wam_driver import WamDriverNode

        for k, v in _ros_env(offset).items():
            if k.startswith("ROS_"):
                monkeypatch.setenv(k, v)
        params = {"simulate": "true", "wake_wait": "0.3", "sim_activate_delay": "0.2",
                  "sim_heartbeat_timeout": "2.0", "autostart": "false", **params}
        args = ["--ros-args"] + [x for k, v in params.items() for x in ("-p", f"{k}:={v}")]
        rclpy.init(args=args)
        self.rclpy = rclpy
        self.node = WamDriverNode()
        assert self.node.trigger_configure() == TransitionCallbackReturn.SUCCESS
        assert self.node.trigger_activate() == TransitionCallbackReturn.SUCCESS

    def wait(self, cond, timeout=20.0):
        t = time.monotonic()
        while not cond():
            assert time.monotonic() - t < timeout, "timed out"
            time.sleep(0.02)

    def close(self):
        n = self.node
        try:
            n.release()
            n.destroy_node()
        finally:
            self.rclpy.try_shutdown()


def test_node_loop_exception_latches_a_fault(monkeypatch, capfd):
    # an exception in the loop thread (here: publishing on a publisher destroyed under it, as at shutdown) must
    # not end the loop silently with the pucks on their last torque: it trips the driver's fault
    h = InProcessNode(monkeypatch, offset=4)
    try:
        n = h.node
        h.wait(lambda: n.core.active and n.js_published > 50)
        sim = n.sim
        assert all(p.props["MODE"] == 2 for p in sim.pucks.values())
        n.destroy_publisher(n.js_pub)
        h.wait(lambda: n.core.fault is not None)
        assert n.core.fault.startswith("loop exception: ") and "Destroyable" in n.core.fault, n.core.fault
        time.sleep(0.3)
        published = n.js_published
        time.sleep(0.3)
        assert n.js_published == published                          # no fresh joint states any more
        assert n._loop is not None and n._loop.is_alive()          # the loop runs on, faulted
        assert n.fault_stamp is not None
        # zero torque, pucks idle: what the fault path sends (the simulated arm shows it)
        assert all(p.props["MODE"] == 0 for p in sim.pucks.values())
        assert np.all(sim.motor_torque() == 0)
        st = {s.name: s for s in n.diagnostics_msg().status}[DRIVER_STATUS]
        level = int.from_bytes(st.level, "little") if isinstance(st.level, bytes) else int(st.level)
        assert level == 2 and st.message == n.core.fault                   # DiagnosticStatus.ERROR
        vals = {kv.key: kv.value for kv in st.values}
        assert vals["state"] == "FAULT" and int(vals["loop_exceptions"]) >= 1
    finally:
        h.close()
    err = capfd.readouterr()
    log = err.out + err.err
    assert log.count("unexpected exception in the control loop") == 1, log[-3000:]
    assert "Traceback (most recent call last)" in log


def test_node_configure_fails_with_reason_without_bus():
    # socketcan on a channel that does not exist: configure fails, the process says why and exits non-zero
    node = NodeProcess({"can_interface": "socketcan", "can_channel": "nosuchcan9"}, offset=2)
    try:
        node.proc.wait(60)
    finally:
        log = node.stop()
    assert node.proc.returncode == 1
    assert "configure failed" in log


def test_node_on_the_wall_clock_as_on_a_real_arm():
    """A real arm's configuration: no simulated time, the loop on the wall clock (rt.DeadlineLoop) with
    ``loop_priority``. The arm here is fake_wam's main() on a python-can virtual channel in the node's own process
    (a virtual channel does not cross processes), following the wall clock as real pucks do."""
    import subprocess
    import sys
    import uuid

    chan = f"wam-wall-{uuid.uuid4().hex}"
    env = _ros_env(0)
    code = (
        "import sys, threading\n"
        "from cts_ros.nodes import fake_wam, wam_driver\n"
        "threading.Thread(target=fake_wam.main, daemon=True, kwargs=dict(argv=['--interface', 'virtual', "
        f"'--channel', '{chan}', '--duration', '600', '--activate-when-polled', '0.5', "
        "'--boot-time', '0.1'])).start()\n"
        "sys.exit(wam_driver.main(sys.argv))\n")
    args = [sys.executable, "-c", code, "--ros-args", "-p", "can_interface:=virtual", "-p", f"can_channel:={chan}",
            "-p", "loop_priority:=10", "-p", "wake_wait:=0.3", "-p", "reply_timeout:=2.0",
            "-p", "max_missed_ticks:=200"]  # a fake in a Python thread, not pucks: replies come when it gets the GIL
    # (reply_timeout 2 s, 3 tries: the fake first listens for 1 s for another arm before it answers, longer when busy)
    proc = subprocess.Popen(args, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        out = _probe(env, '''
            t0 = time.time()
            while time.time() - t0 < 60 and len(js) < 300:
                spin(0.1)
            out["n"] = len(js)
            out["stamps"] = [m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for m in js]
            out["wall"] = time.time()
            t0 = time.time()
            while time.time() - t0 < 30 and not any(s.name == names.DRIVER_STATUS for a in diag for s in a.status):
                spin(0.1)
            out["drv"] = [{kv.key: kv.value for kv in s.values} for a in diag for s in a.status
                          if s.name == names.DRIVER_STATUS]
        ''')
    finally:
        proc.send_signal(2)
        try:
            log = proc.communicate(timeout=15)[0]
        except subprocess.TimeoutExpired:
            proc.kill()
            log = proc.communicate()[0]
    assert out["n"] >= 300, log
    st = out["stamps"]
    assert all(b > a for a, b in zip(st, st[1:])), "joint_states stamps must increase"
    # wall-clock stamps (seconds since the epoch), not simulated time starting near zero
    assert st[0] > 1e9 and st[-1] <= out["wall"] + 1.0
    assert out["drv"] and out["drv"][-1]["state"] not in ("FAULT", "UNCONFIGURED"), (out["drv"][-1], log)
    assert "Traceback" not in log and "loop exception" not in log, log
    assert "/clock" not in log, log   # no simulated time on this path
