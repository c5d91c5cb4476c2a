"""cts_demo and launch/cts_wam.launch.py: the whole stack (controller + wam_driver with its simulated pucks) as
real processes, and the launch file starting the same nodes with the same parameters.

The end-to-end tests run ``python -m cts_ros.demo`` from the colcon install (the children resolved like
``ros2 run``), each in a ROS_DOMAIN_ID of its own, and check what was seen on the topics (its rosbag2), not the
demo's own word only.
"""
from __future__ import annotations

import importlib.util
import math
import re
import signal
import subprocess
import sys
import threading
import time
import types
from pathlib import Path

import numpy as np
import pytest
import yaml

from conftest import ROOT, new_domain_id, ros_env
from stack_run import DemoOutput, measured_clearance, read_bag

from cts_ros.names import DIAGNOSTICS, DRIVER_STATUS, JOINT_STATES, OBSTACLES
from cts_ros.stack import DRIVER_RT_PRIORITY, command_line, params_yaml, stack_nodes

RUN_TIMEOUT = 900  # s: generous, a loaded machine is slow; no timing is asserted


# --- the launch file against the demo (no processes) ---------------------------------------------------------
class _Rec:
    """Stand-in for a launch / launch_ros class: records its arguments."""

    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


def _load_launch_file(monkeypatch, share: Path, launch_file: str = "cts_wam.launch.py"):
    launch = types.ModuleType("launch")
    launch.LaunchDescription = lambda entities: list(entities)
    actions = types.ModuleType("launch.actions")
    actions.DeclareLaunchArgument = type("DeclareLaunchArgument", (_Rec,), {})
    actions.OpaqueFunction = type("OpaqueFunction", (_Rec,), {})
    subs = types.ModuleType("launch.substitutions")

    class LaunchConfiguration:
        def __init__(self, name):
            self.name = name

        def perform(self, context):
            return context[self.name]

    subs.LaunchConfiguration = LaunchConfiguration
    lros = types.ModuleType("launch_ros")
    lros_actions = types.ModuleType("launch_ros.actions")
    lros_actions.Node = type("Node", (_Rec,), {})
    ament = types.ModuleType("ament_index_python.packages")
    ament.get_package_share_directory = lambda pkg: str(share)
    for name, mod in {"launch": launch, "launch.actions": actions, "launch.substitutions": subs,
                      "launch_ros": lros, "launch_ros.actions": lros_actions,
                      "ament_index_python.packages": ament}.items():
        monkeypatch.setitem(sys.modules, name, mod)
    spec = importlib.util.spec_from_file_location(launch_file.split(".")[0], ROOT / "launch" / launch_file)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize("scenario, method, bus", [("wam_one_pole", "", ""), ("wam_two_poles", "obstacle_priority", ""),
                                                   ("wam_one_pole", "", "vcan0")])
def test_launch_file_starts_what_the_demo_starts(monkeypatch, tmp_path, scenario, method, bus):
    share = ROOT  # config/*.yaml relative to it, as in the installed share directory
    mod = _load_launch_file(monkeypatch, share)
    entities = mod.generate_launch_description()
    declared = {e.args[0]: e.kwargs["default_value"] for e in entities if type(e).__name__ == "DeclareLaunchArgument"}
    assert declared == {"scenario": "wam_one_pole", "method": "", "bus": "", "sim": "false"}
    (opaque,) = [e for e in entities if type(e).__name__ == "OpaqueFunction"]
    if bus:   # a bus name alone never starts a simulator
        with pytest.raises(RuntimeError, match="sim:=true"):
            opaque.kwargs["function"]({"scenario": scenario, "method": method, "bus": bus, "sim": "false"})
    nodes = opaque.kwargs["function"]({"scenario": scenario, "method": method, "bus": bus,
                                       "sim": "true" if bus else "false"})

    specs = stack_nodes(scenario, method or None, bus or None, sim=True)
    assert [n.kwargs["executable"] for n in nodes] == [s.executable for s in specs]
    names = [s.name for s in specs]
    assert "controller" in names and "wam_driver" in names and (("fake_wam" in names) == bool(bus))
    lib = tmp_path / "lib"
    for node, spec in zip(nodes, specs):
        assert node.kwargs["package"] == "cts_ros"
        # what the demo runs for this node: the same executable, files and overrides
        over = tmp_path / f"{spec.name}.yaml"
        over.write_text(params_yaml(spec))
        cmd = command_line(spec, lib, share, over if spec.ros and spec.parameters else None)
        assert cmd[0] == str(lib / node.kwargs["executable"])
        if not spec.ros:
            assert "parameters" not in node.kwargs and cmd[1:] == node.kwargs["arguments"]
            continue
        files = [cmd[i + 1] for i, a in enumerate(cmd) if a == "--params-file"]
        launch_files = [p for p in node.kwargs["parameters"] if isinstance(p, str)]
        (launch_dict,) = [p for p in node.kwargs["parameters"] if isinstance(p, dict)]
        assert files[:len(launch_files)] == launch_files and all(Path(f).is_file() for f in launch_files)
        demo_over = yaml.safe_load(Path(files[-1]).read_text())["/**"]["ros__parameters"]
        assert demo_over == launch_dict
    ctl = next(n for n in nodes if n.kwargs["executable"] == "controller").kwargs["parameters"][-1]
    assert ctl["start_task"] == scenario and (ctl.get("method") == method if method else "method" not in ctl)
    assert len(ctl["obstacle_shapes"]) == {"wam_one_pole": 1, "wam_two_poles": 2}[scenario]
    drv = next(n for n in nodes if n.kwargs["executable"] == "wam_driver").kwargs["parameters"][-1]
    # simulated time in both: the in-process simulated WAM, or fake_wam on the bus with the driver's ticks as clock
    assert drv == ({"can_interface": "socketcan", "can_channel": bus, "sim_time": True, "sim_lockstep": True} if bus
                   else {"can_interface": "sim", "sim_lockstep": True})
    assert ctl["use_sim_time"] is True and ctl["loop_priority"] == 0
    if bus:
        fake = next(n for n in nodes if n.kwargs["executable"] == "fake_wam").kwargs["arguments"]
        assert fake[fake.index("--tick-rate") + 1] == "500"


def test_set_overrides_reach_the_nodes_and_bad_ones_are_refused(tmp_path):
    from cts_ros.stack import apply_sets, without_realtime

    specs = stack_nodes("wam_one_pole", None, "vcan0", sim=True)
    out = apply_sets(specs, ["wam_driver.rate_hz=20.0", "controller.rate_hz=20", "wam_driver.kp=[1.0, 2.0]",
                             "controller.state_timeout=2",
                             "fake_wam.heartbeat_timeout=30", "fake_wam.report=/tmp/r.json"])
    by = {s.name: s for s in out}
    assert [s.name for s in out] == [s.name for s in specs]  # same nodes, same order
    assert by["wam_driver"].parameters == {**specs[1].parameters, "rate_hz": 20.0, "kp": [1.0, 2.0]}
    assert by["controller"].parameters["state_timeout"] == 2
    assert by["fake_wam"].arguments[-4:] == ("--heartbeat-timeout", "30", "--report", "/tmp/r.json")
    # fake_wam's clock follows the driver's rate: one period per position request
    assert by["fake_wam"].arguments[by["fake_wam"].arguments.index("--tick-rate") + 1] == "20"
    # what the process is given: the override wins over the shipped file (last params file)
    over = tmp_path / "drv.yaml"
    over.write_text(params_yaml(by["wam_driver"]))
    assert yaml.safe_load(over.read_text())["/**"]["ros__parameters"]["rate_hz"] == 20.0
    assert command_line(by["wam_driver"], tmp_path, ROOT, over)[-1] == str(over)
    for bad in ("wam_driver.rate_hz", "rate_hz=3", "nosuchnode.x=1", "controller.k=[1,", "wam_driver.rate_hz=50"):
        with pytest.raises(ValueError, match="--set"):
            apply_sets(specs, [bad])
    # a simulated stack takes no real-time priority from the processes it simulates for; without_realtime keeps it so
    rt = without_realtime(specs)
    assert all(s.parameters.get("loop_priority", 0) == 0 for s in rt + specs)
    assert next(s for s in rt if s.name == "controller").parameters["loop_priority"] == 0
    assert next(s for s in specs if s.name == "controller").parameters["loop_priority"] == 0
    # the demo refuses a bad override before starting anything
    r = subprocess.run([sys.executable, "-m", "cts_ros.demo", "wam_one_pole", "--out", str(tmp_path / "o"),
                        "--set", "nosuchnode.x=1"], env=ros_env(), capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and "no node 'nosuchnode'" in r.stderr, r.stdout + r.stderr
    # and a bus without --sim: cts_demo never starts a simulator on a bus it was not told is simulated
    r = subprocess.run([sys.executable, "-m", "cts_ros.demo", "wam_one_pole", "--out", str(tmp_path / "o"),
                        "--bus", "can0"], env=ros_env(), capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and "--bus can0 needs --sim" in r.stderr, r.stdout + r.stderr
    assert "started" not in r.stdout, r.stdout


def test_a_bus_alone_never_starts_a_simulator_and_the_real_arm_launch_has_none(monkeypatch, tmp_path):
    """Issue 10: stack_nodes refuses a bus without an explicit sim; the real-arm launch file starts the driver on
    the bus (listen_only as its argument, wall clock, real-time) and the controller, no fake_wam, with the
    parameters of stack_nodes(..., sim=False)."""
    with pytest.raises(ValueError, match="never starts a simulator"):
        stack_nodes("wam_one_pole", None, "can0")
    with pytest.raises(ValueError, match="needs its CAN bus"):
        stack_nodes("wam_one_pole", None, None, sim=False)
    real = stack_nodes(None, None, "can0", sim=False)
    assert [s.name for s in real] == ["wam_driver", "controller"]
    drv, ctl = real
    assert drv.parameters == {"can_interface": "socketcan", "can_channel": "can0", "listen_only": False,
                              "loop_priority": DRIVER_RT_PRIORITY}
    # the driver's loop above the controller's, as libbarrett runs it (a parameter: the launch file applies it too)
    ctl_priority = yaml.safe_load((ROOT / "config" / "controller.yaml").read_text())["/**"]["ros__parameters"][
        "loop_priority"]
    assert (DRIVER_RT_PRIORITY > ctl_priority > 0 and "use_sim_time" not in ctl.parameters
            and "start_task" not in ctl.parameters)
    share = ROOT
    mod = _load_launch_file(monkeypatch, share, "cts_wam_real.launch.py")
    entities = mod.generate_launch_description()
    declared = {e.args[0]: e.kwargs["default_value"] for e in entities if type(e).__name__ == "DeclareLaunchArgument"}
    assert declared == {"bus": "can0", "listen_only": "true", "scenario": "", "method": ""}
    (opaque,) = [e for e in entities if type(e).__name__ == "OpaqueFunction"]
    for listen in ("true", "false"):
        nodes = opaque.kwargs["function"]({"bus": "can0", "listen_only": listen, "scenario": "", "method": ""})
        specs = stack_nodes(None, None, "can0", sim=False, listen_only=listen == "true")
        assert [n.kwargs["executable"] for n in nodes] == ["wam_driver", "controller"]   # never fake_wam
        for node, spec in zip(nodes, specs):
            (launch_dict,) = [p for p in node.kwargs["parameters"] if isinstance(p, dict)]
            assert launch_dict == spec.parameters
            files = [p for p in node.kwargs["parameters"] if isinstance(p, str)]
            assert files == [str(p) for p in spec.params_paths(share)]
        assert nodes[0].kwargs["parameters"][-1]["listen_only"] is (listen == "true")


# --- the full stack, real processes --------------------------------------------------------------------------
def _env(domain: int) -> dict:
    return ros_env(domain)


def _start_demo(tmp_path: Path, scenario: str, domain: int, *extra: str, prefix: tuple = (),
                timeout: float = RUN_TIMEOUT) -> subprocess.Popen:
    cmd = [*prefix, sys.executable, "-m", "cts_ros.demo", scenario, "--out", str(tmp_path / "out"),
           "--domain-id", str(domain), "--timeout", str(timeout - 60), *extra]
    return subprocess.Popen(cmd, env=_env(domain), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            cwd=tmp_path)


def _interrupt(p: subprocess.Popen) -> None:
    """A demo still running when its test ends (a failed assertion): Ctrl-C it, as a user would."""
    if p.poll() is None:
        p.send_signal(signal.SIGINT)
        p.wait(timeout=60)


class _BadObstacles:
    """A node of the test that publishes malformed `obstacles` messages into the demo's domain."""

    def __init__(self, domain: int, n_shapes: int) -> None:
        import rclpy
        from geometry_msgs.msg import Pose, PoseArray
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.node = rclpy.create_node("bad_obstacles", context=self.ctx)
        self.pub = self.node.create_publisher(PoseArray, OBSTACLES,
                                              QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
        nan = PoseArray()
        p = Pose()
        p.position.x = math.nan
        nan.poses = [p]
        extra = PoseArray()
        extra.poses = [Pose() for _ in range(n_shapes + 1)]  # one pose more than the scenario has shapes
        self.msgs = [nan, extra]

    def publish(self, count: int, match_timeout: float = 120.0) -> None:
        end = time.monotonic() + match_timeout
        while self.pub.get_subscription_count() == 0:  # discovery first: unmatched messages go nowhere
            assert time.monotonic() < end, "the controller never subscribed to obstacles"
            time.sleep(0.1)
        time.sleep(0.5)
        for i in range(count):
            self.pub.publish(self.msgs[i % len(self.msgs)])
            time.sleep(0.05)

    def close(self) -> None:
        import rclpy

        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


# wam_two_poles_swivel: the start from which task motion alone collides (note 12), where CTS must do the work
@pytest.mark.parametrize("scenario", ["wam_one_pole", "wam_two_poles", "wam_two_poles_swivel"])
def test_full_stack_task_completes_without_collision(installed, tmp_path, scenario):
    """Full stack on the driver's in-process simulated bus: the arm starts at the WAM home pose, the controller
    approaches the scenario's start, runs the task to the goal with self motion; a burst of malformed obstacle
    messages mid-task is rejected and the task goes on; commands and states flow through the whole chain (the
    nodes' own counters, which the recorder cannot distort by dropping messages on a loaded machine)."""
    from cts_ros.core.scenario import load_scenario

    domain = new_domain_id()
    p = _start_demo(tmp_path, scenario, domain)
    out = DemoOutput(p)
    bad = None
    try:
        assert out.wait_for(r"controller: (tracking|self_motion) task", RUN_TIMEOUT), out.text()
        bad = _BadObstacles(domain, len(load_scenario(scenario).obstacles))
        bad.publish(20)
        rc = p.wait(timeout=RUN_TIMEOUT)
    finally:
        if bad is not None:
            bad.close()
        _interrupt(p)
    text = out.text()
    assert rc == 0, text
    assert "success:              yes" in text, text
    bag = read_bag(tmp_path / "out" / "rosbag")
    # commands and states flowed through the whole chain
    assert len(bag["joint_commands"]) > 1000 and len(bag["joint_states"]) > 500, text
    assert bag["obstacles"] > 0
    qs, h = measured_clearance(scenario, bag["joint_states"])
    assert np.min(h) > 0.0, f"min clearance {np.min(h)}"
    sc = load_scenario(scenario)
    # the arm started at home (not at the scenario's start) and really ended at the goal
    assert np.max(np.abs(qs[0] - sc.q0)) > 0.5
    tip = sc.robot.tip_pose(qs[-1]).translation
    assert np.linalg.norm(tip - sc.goal.translation) < 0.01
    phases = [d.get("phase") for d in bag["controller"]]
    assert "approach" in phases and "task" in phases and phases.index("approach") < phases.index("task")
    states = {d.get("state") for d in bag["controller"] if d.get("phase") == "approach"}
    assert states <= {"tracking", "fault"}, states  # issue-3 state names; approach reported as tracking
    last = bag["controller"][-1]
    assert last["state"] == "done" and last["goal_reached"] is True
    assert last["goal"]["status"] == "succeeded" and last["goal"]["source"] == "start_task", last["goal"]
    assert int(last["self_motion_periods"]) >= 1
    assert int(last["rejected_obstacles"]) > 0  # the malformed messages were refused (and the task still finished)
    # no wall-clock rates here (CI machines differ; cts_demo prints them, node_bench and wam_bench measure them):
    # both nodes ran at the configured 500 Hz and counted their ticks, and the driver never published a joint state
    # that no tick measured
    task = [d for d in bag["controller"] if d.get("phase") == "task" and d.get("state") != "done"]
    assert task and all(float(d["rate_hz"]) == 500.0 for d in task)
    assert int(last["ticks"]) > 1000
    drv = bag["driver"][-1]
    assert 500 < int(drv["joint_states_published"]) <= int(drv["ticks"]), drv
    assert bag["driver"] and all(d.get("state") != "FAULT" for d in bag["driver"])
    for png in ("distances.png", "indicators.png", "joints.png", "snapshots.png"):
        assert (tmp_path / "out" / png).stat().st_size > 1000


def test_full_stack_pinned_to_one_core_has_the_offline_outcome(installed, tmp_path):
    """Every process of the stack on one core (taskset -c 0): slower than real time on every machine here. The
    simulation is the clock, so a slow host changes how long the run takes, not what the arm does: the task
    succeeds with the outcome of the offline run (cts_sim): the same self-motion periods and behaviours, and a
    measured clearance within 1 mm of the offline one. The demo prints the real-time factor it achieved."""
    import json

    scenario = "wam_one_pole"
    r = subprocess.run([sys.executable, "-m", "cts_ros.cli.sim", scenario, "--json"], env=ros_env(),
                       capture_output=True, text=True, timeout=RUN_TIMEOUT)
    offline = json.loads(r.stdout)
    assert offline["success"], offline
    domain = new_domain_id()
    p = _start_demo(tmp_path, scenario, domain, prefix=("taskset", "-c", "0"), timeout=2 * RUN_TIMEOUT)
    out = DemoOutput(p)
    rc = p.wait(timeout=2 * RUN_TIMEOUT)
    text = out.text()
    assert rc == 0 and "success:              yes" in text, text
    assert re.search(r"real-time factor [0-9.]+", text), text
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["success"] and summary["goal_reached"], summary
    assert abs(summary["min_clearance_task"] - offline["min_clearance"]) < 1e-3, (summary, offline["min_clearance"])
    assert summary["self_motion_periods"] == len(offline["self_motion"]), (summary, offline["self_motion"])
    assert {b for _, _, b in summary["periods"]} == {p["behavior"] for p in offline["self_motion"]}, summary
    assert summary["decision_wait_ticks"] == 0, summary          # the clock waited for the decisions
    assert 0 < summary["real_time_factor"] <= 1.05, summary   # never ahead of real time


def test_killing_the_controller_mid_task_leaves_the_driver_holding(installed, tmp_path):
    domain = new_domain_id()
    p = _start_demo(tmp_path, "wam_one_pole", domain, "--no-record", "--no-plots")
    out = DemoOutput(p)
    try:
        m = out.wait_for(r"started controller \(pid (\d+)", RUN_TIMEOUT)
        assert m, out.text()
        assert out.wait_for(r"controller: (tracking|self_motion) task", RUN_TIMEOUT), out.text()
        import os

        os.kill(int(m.group(1)), signal.SIGKILL)
        rc = p.wait(timeout=RUN_TIMEOUT)
    finally:
        _interrupt(p)
    text = out.text()
    assert rc == 1, text
    assert "controller exited with code -9" in text, text
    assert "wam_driver: holding the measured position" in text, text
    assert "stopped wam_driver" in text, text


def test_ctrl_c_stops_every_process(installed, tmp_path):
    import os

    domain = new_domain_id()
    p = _start_demo(tmp_path, "wam_one_pole", domain, "--no-record", "--no-plots")
    out = DemoOutput(p)
    try:
        pids = [int(m) for m in (out.wait_for(rf"started {n} \(pid (\d+)", RUN_TIMEOUT).group(1)
                                 for n in ("wam_driver", "controller"))]
        assert out.wait_for(r"controller: tracking approach", RUN_TIMEOUT), out.text()
        p.send_signal(signal.SIGINT)  # what Ctrl-C in its terminal sends
        rc = p.wait(timeout=RUN_TIMEOUT)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(timeout=60)
    text = out.text()
    assert rc == 1 and "interrupted (SIGINT)" in text, text
    assert "stopped controller" in text and "stopped wam_driver" in text, text
    for pid in pids:  # none left behind
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)


class _ArmProbe:
    """A node of the test in the demo's domain: records joint_states and the driver's diagnostics as they appear on
    the topics (stamps and the test's own reception), and calls the driver's simulation-only fault services."""

    def __init__(self, domain: int) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState

        from rclpy.parameter import Parameter

        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        # on the stack's clock (the simulation's /clock), as every node of the stack
        self.node = rclpy.create_node("arm_probe", context=self.ctx,
                                      parameter_overrides=[Parameter("use_sim_time", value=True)])
        self.lock = threading.Lock()
        self.js: list[float] = []  # header stamps (simulated s) of every joint state seen
        self.driver: list[dict] = []  # the driver's status: level, message, stamp, key values
        deep = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self.node.create_subscription(JointState, JOINT_STATES, self._on_js, deep)
        self.node.create_subscription(DiagnosticArray, DIAGNOSTICS, self._on_diag, deep)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self._stop = threading.Event()
        self._spin = threading.Thread(target=self._run, daemon=True)
        self._spin.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            self.ex.spin_once(timeout_sec=0.05)

    def _on_js(self, m) -> None:
        with self.lock:
            self.js.append(m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec)

    def _on_diag(self, m) -> None:
        stamp = m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec
        for st in m.status:
            if st.name == DRIVER_STATUS:
                level = int.from_bytes(st.level, "little") if isinstance(st.level, bytes) else int(st.level)
                with self.lock:
                    self.driver.append({"level": level, "message": st.message, "stamp": stamp,
                                        **{v.key: v.value for v in st.values}})

    def call(self, srv_type, name: str, request, timeout: float = 120.0):
        cli = self.node.create_client(srv_type, name)
        assert cli.wait_for_service(timeout_sec=timeout), f"no service {name}"
        fut = cli.call_async(request)
        end = time.monotonic() + timeout
        while not fut.done():
            assert time.monotonic() < end, f"{name}: no response"
            time.sleep(0.01)
        return fut.result(), self.node.get_clock().now().nanoseconds * 1e-9   # when the response came (simulated)

    def close(self) -> None:
        import rclpy

        self._stop.set()
        self._spin.join(timeout=10)
        self.ex.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


def test_silencing_the_simulated_arm_mid_task_faults_the_driver_and_the_demo_says_so(installed, tmp_path):
    """Mid-task, the test silences the driver's in-process simulated pucks (``~/sim/silence``, simulate mode only):
    the driver must fault (ERROR diagnostics naming the missing replies), publish no joint state measured after
    that, and the demo must stop, exit non-zero and name the driver's fault."""
    from std_srvs.srv import SetBool

    domain = new_domain_id()
    p = _start_demo(tmp_path, "wam_one_pole", domain, "--no-plots")
    out = DemoOutput(p)
    probe = None
    try:
        assert out.wait_for(r"controller: (tracking|self_motion) task", RUN_TIMEOUT), out.text()
        probe = _ArmProbe(domain)
        end = time.monotonic() + 120
        while len(probe.js) < 50:  # the probe sees the arm moving before it silences it
            assert time.monotonic() < end and p.poll() is None, out.text()
            time.sleep(0.1)
        resp, t_silenced = probe.call(SetBool, "/wam_driver/sim/silence", SetBool.Request(data=True))
        assert resp.success and "silenced" in resp.message, resp.message
        rc = p.wait(timeout=RUN_TIMEOUT)
    finally:
        if probe is not None:
            probe.close()
        _interrupt(p)
    text = out.text()
    # the demo: non-zero, names the driver and the arm's fault, stopped everything
    assert rc == 1, text
    assert re.search(r"wam_driver faulted: puck \d missed \d+ consecutive position replies", text), text
    assert "failed part:          wam_driver" in text, text
    assert "no joint_states stamped after the fault arrived" in text, text
    assert "stopped controller" in text and "stopped wam_driver" in text, text

    # what the test itself saw on the topics
    with probe.lock:
        js, drv = list(probe.js), list(probe.driver)
    assert sum(1 for s in js if s < t_silenced) >= 50, len(js)
    faults = [d for d in drv if d["state"] == "FAULT"]
    assert faults, drv[-3:]
    first = faults[0]
    assert first["level"] == 2, first  # DiagnosticStatus.ERROR
    assert "all pucks silent" in first["message"] and first["message"] == first["fault"], first
    t_fault = float(first["fault_stamp"])
    assert t_fault >= t_silenced - 1.0, (t_fault, t_silenced)  # this fault, not an earlier one
    assert all(d["state"] != "FAULT" for d in drv if d["stamp"] < t_silenced - 1.0), "faulted before the silence"
    # no joint state pretending to be fresh: none measured after the fault; after the silence at most the one
    # tick whose replies were already in
    assert [s for s in js if s > t_fault] == [], (t_fault, js[-5:])
    assert sum(1 for s in js if s > t_silenced) <= 1, (t_silenced, js[-5:])
    # ... while the driver was alive and kept reporting its fault for over a second (it was not just stopped)
    later = [d for d in faults if d["stamp"] > t_fault + 1.0]
    assert later, faults
    assert all(d["joint_states_published"] == first["joint_states_published"] for d in later), later
    # the demo's recording agrees: the fault is in its rosbag, and no joint state after it
    bag = read_bag(tmp_path / "out" / "rosbag")
    assert any(d.get("state") == "FAULT" for d in bag["driver"])
    stamps = [t for t, _, _ in bag["joint_states"]]
    assert len(stamps) > 100 and max(stamps) <= t_fault, (max(stamps), t_fault)
