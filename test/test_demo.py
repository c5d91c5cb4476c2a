"""cts_demo and launch/cts_wam.launch.py: the whole stack (controller + wam_driver with its simulated pucks) as
real processes, and the launch file starting the same nodes with the same parameters.

The end-to-end tests run ``python -m cts_ros.cts_demo`` from the colcon install (the children resolved like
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

from conftest import INSTALL, ROOT, new_domain_id, ros_env

from cts_ros.stack import command_line, params_yaml, stack_nodes

RUN_TIMEOUT = 900  # s: generous, a loaded machine is slow; no timing is asserted


# --- the launch file against the demo (no processes) ---------------------------------------------------------
class _Rec:
    """Stand-in for a launch / launch_ros class: records its arguments."""

    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


def _load_launch_file(monkeypatch, share: Path):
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
    spec = importlib.util.spec_from_file_location("cts_wam_launch", ROOT / "launch" / "cts_wam.launch.py")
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
    assert declared == {"scenario": "wam_one_pole", "method": "", "bus": ""}
    (opaque,) = [e for e in entities if type(e).__name__ == "OpaqueFunction"]
    nodes = opaque.kwargs["function"]({"scenario": scenario, "method": method, "bus": bus})

    specs = stack_nodes(scenario, method or None, bus or None)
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
    assert drv == ({"simulate": False, "can_interface": "socketcan", "can_channel": bus} if bus
                   else {"simulate": True, "sim_heartbeat_timeout": 0.5})


# --- the full stack, real processes --------------------------------------------------------------------------
def _env(domain: int) -> dict:
    return ros_env(domain)


def _start_demo(tmp_path: Path, scenario: str, domain: int, *extra: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "cts_ros.cts_demo", scenario, "--out", str(tmp_path / "out"),
           "--domain-id", str(domain), "--timeout", str(RUN_TIMEOUT - 60), *extra]
    return subprocess.Popen(cmd, env=_env(domain), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            cwd=tmp_path)


class _Lines:
    """The demo's output, read in a thread; wait for a line matching a pattern."""

    def __init__(self, p: subprocess.Popen) -> None:
        self.p, self.lines, self.done, self.cv = p, [], False, threading.Condition()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.p.stdout:
            with self.cv:
                self.lines.append(line.rstrip("\n"))
                self.cv.notify_all()
        with self.cv:
            self.done = True
            self.cv.notify_all()

    def text(self) -> str:
        with self.cv:
            return "\n".join(self.lines)

    def wait_for(self, pattern: str, timeout: float) -> re.Match | None:
        end = time.monotonic() + timeout
        rx = re.compile(pattern)
        with self.cv:
            seen = 0
            while True:
                for s in self.lines[seen:]:
                    m = rx.search(s)
                    if m:
                        return m
                seen = len(self.lines)
                left = end - time.monotonic()
                if self.done or left <= 0:
                    return None
                self.cv.wait(timeout=min(left, 1.0))


def _read_bag(path: Path) -> dict:
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    out: dict = {"joint_states": [], "joint_commands": [], "controller": [], "driver": [], "obstacles": 0}
    with Reader(path) as r:
        for conn, t, raw in r.messages():
            m = store.deserialize_cdr(raw, conn.msgtype)
            if conn.topic == "joint_states":
                out["joint_states"].append((list(m.name), np.array(m.position, dtype=float)))
            elif conn.topic == "joint_commands":
                out["joint_commands"].append(np.array(m.data, dtype=float))
            elif conn.topic == "/diagnostics":
                for st in m.status:
                    kv = {v.key: v.value for v in st.values}
                    if st.name == "cts_ros: controller":
                        out["controller"].append(kv)
                    elif st.name == "wam_driver: driver":
                        out["driver"].append(kv)
            elif conn.topic == "obstacles":
                out["obstacles"] += 1
    return out


class _BadObstacles:
    """A node of the test that publishes malformed `obstacles` messages into the demo's domain."""

    def __init__(self, domain: int) -> None:
        import rclpy
        from geometry_msgs.msg import Pose, PoseArray
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.node = rclpy.create_node("bad_obstacles", context=self.ctx)
        self.pub = self.node.create_publisher(PoseArray, "obstacles",
                                              QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
        nan = PoseArray()
        p = Pose()
        p.position.x = math.nan
        nan.poses = [p]
        two = PoseArray()
        two.poses = [Pose(), Pose()]  # two poses for the scenario's one shape
        self.msgs = [nan, two]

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


def _tip_clearance(scenario: str, states: list) -> tuple[np.ndarray, np.ndarray]:
    """H* of every measured configuration, computed here from joint_states (not the controller's figure)."""
    from cts_ros.core.distance import DistanceField
    from cts_ros.core.scenario import load_scenario

    sc = load_scenario(scenario)
    names = list(sc.robot.joint_names)
    field = DistanceField(sc.robot, sc.obstacles)
    qs = np.array([pos[[nm.index(n) for n in names]] for nm, pos in states])
    return qs, np.array([field.hstar(q) for q in qs])


@pytest.mark.parametrize("scenario", ["wam_one_pole"])
def test_full_stack_task_completes_without_collision(installed, tmp_path, scenario):
    """Full stack on the driver's in-process simulated bus: the arm starts at the WAM home pose, the controller
    approaches the scenario's start, runs the task to the goal; a burst of malformed obstacle messages mid-task
    is rejected and the task goes on."""
    from cts_ros.core.scenario import load_scenario

    domain = new_domain_id()
    p = _start_demo(tmp_path, scenario, domain)
    out = _Lines(p)
    bad = None
    try:
        assert out.wait_for(r"controller: (tracking|self_motion) task", RUN_TIMEOUT), out.text()
        bad = _BadObstacles(domain)
        bad.publish(20)
        rc = p.wait(timeout=RUN_TIMEOUT)
    finally:
        if bad is not None:
            bad.close()
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
            p.wait(timeout=60)
    text = out.text()
    assert rc == 0, text
    assert "success:              yes" in text, text
    bag = _read_bag(tmp_path / "out" / "rosbag")
    # commands and states flowed through the whole chain
    assert len(bag["joint_commands"]) > 1000 and len(bag["joint_states"]) > 500, text
    assert bag["obstacles"] > 0
    qs, h = _tip_clearance(scenario, bag["joint_states"])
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
    assert last["state"] == "done" and last["goal_reached"] == "true"
    assert int(last["rejected_obstacles"]) > 0  # the malformed messages were refused...
    assert bag["driver"] and all(d.get("state") != "FAULT" for d in bag["driver"])
    for png in ("distances.png", "indicators.png", "joints.png", "snapshots.png"):
        assert (tmp_path / "out" / png).stat().st_size > 1000


def test_killing_the_controller_mid_task_leaves_the_driver_holding(installed, tmp_path):
    domain = new_domain_id()
    p = _start_demo(tmp_path, "wam_one_pole", domain, "--no-record", "--no-plots")
    out = _Lines(p)
    try:
        m = out.wait_for(r"started controller \(pid (\d+)", RUN_TIMEOUT)
        assert m, out.text()
        assert out.wait_for(r"controller: (tracking|self_motion) task", RUN_TIMEOUT), out.text()
        import os

        os.kill(int(m.group(1)), signal.SIGKILL)
        rc = p.wait(timeout=RUN_TIMEOUT)
    finally:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
            p.wait(timeout=60)
    text = out.text()
    assert rc == 1, text
    assert "controller exited with code -9" in text, text
    assert "wam_driver: holding the measured position" in text, text
    assert "stopped wam_driver" in text, text


def test_ctrl_c_stops_every_process(installed, tmp_path):
    import os

    domain = new_domain_id()
    p = _start_demo(tmp_path, "wam_one_pole", domain, "--no-record", "--no-plots")
    out = _Lines(p)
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
