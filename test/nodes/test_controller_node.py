"""Topic-level tests of the `controller` node: real processes over DDS, no mocks.

The installed `controller` and `ideal_arm` executables run as separate processes, resolved exactly as
`ros2 run cts_ros <exe>` resolves them (conftest.resolve_executable); this test process is the third DDS
participant (a probe node publishing obstacles, goals and garbage, recording commands, states and the controller's
machine-readable ``~/status``).
Every test gets its own ROS_DOMAIN_ID and ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST.

CTS_ROS_TEST_INSTALL=/path/to/install runs the tests against another colcon install base (e.g. a scratch
workspace with work in progress) instead of this repo's install/.

Timeouts are generous for start-up and for Algorithm 2 decisions on a loaded 2-core machine. No test asserts a
rate or a wall-clock duration (hosts differ 5x in speed): "one command per tick" is checked on counts, the
controller's own `ticks` counter (its status) against the commands this probe received; every wait is for
an event, polled up to a generous timeout, so a slow host only makes a test slower.
"""
from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from action_msgs.msg import GoalStatusArray
from geometry_msgs.msg import Pose, PoseArray, PoseStamped
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as hs
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

import conftest
from cts_ros.core.distance import DistanceField, Obstacle
from cts_ros.core.model import load_robot
from cts_ros.core.scenario import load_scenario
from cts_ros.core.trajectory import error_norms

INSTALL_ENV = "CTS_ROS_TEST_INSTALL"
START_TIMEOUT = 90.0  # s: process start-up and DDS discovery on a loaded machine
TASK_TIMEOUT = 400.0  # s: a 12 s task plus Algorithm 2 decisions that may take long on a loaded machine
WAM = [f"wam_j{i}" for i in range(1, 8)]
RATE = 500.0
MAX_VEL = 1.0
# the WAM driver's per-joint velocity limits (config/wam.yaml, the driver limits its reference to them): the WAM
# scenarios run with these as max_joint_velocity, as the shipped config/controller.yaml does
DRIVER_VEL = np.array(yaml.safe_load((Path(__file__).resolve().parents[2] / "config" / "wam.yaml").read_text())
                      ["/**"]["ros__parameters"]["velocity_limits"], dtype=float)
# rad: tests that allow the arm process to stall up to state_timeout (a loaded machine) allow the tracking error
# such a stall makes (the commands go on meanwhile) too; the default 0.1 rad is tested on its own
LOAD_TOLERANT_TRACKING = 0.6
# ticks: commands in flight (published, not yet received here) when a diagnostics message arrives, or received
# ahead of it; the controller's tick counter and the commands received agree within this
COMMANDS_IN_FLIGHT = 50


# --- environment and processes -------------------------------------------------------------------------
def node_env(request) -> dict:
    alt = os.environ.get(INSTALL_ENV)
    if not alt:
        request.getfixturevalue("installed")
        return conftest.ros_env()
    prefix = Path(alt) / "cts_ros"
    site = next((prefix / "lib").glob("python3*/site-packages"))
    env = dict(os.environ)
    env["AMENT_PREFIX_PATH"] = os.pathsep.join(filter(None, [str(prefix), env.get("AMENT_PREFIX_PATH", "")]))
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(site), env.get("PYTHONPATH", "")]))
    env["PATH"] = os.pathsep.join([str(conftest.VENV_BIN), env.get("PATH", "")])
    env["ROS_DOMAIN_ID"] = str(conftest.new_domain_id())
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["PYTHONUNBUFFERED"] = "1"
    return env


def share_dir(env: dict) -> Path:
    return Path(env["AMENT_PREFIX_PATH"].split(os.pathsep)[0]) / "share" / "cts_ros"


class Proc:
    """One installed executable as its own process, output to a log file."""

    def __init__(self, env: dict, exe: str, ros_args: list[str], log: Path) -> None:
        path = conftest.resolve_executable("cts_ros", exe, env)
        assert path.is_file(), f"{path} missing: is `{exe}` an entry point in setup.py and the package built?"
        self.log_path = log
        self._log = open(log, "w")
        self.p = subprocess.Popen([str(path), "--ros-args", *ros_args], env=env, stdout=self._log,
                                  stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)

    def alive(self) -> bool:
        return self.p.poll() is None

    def signal(self, sig: int) -> None:
        if self.alive():
            self.p.send_signal(sig)

    def stop(self) -> str:
        if self.alive():
            self.p.send_signal(signal.SIGCONT)
            self.p.send_signal(signal.SIGINT)
            try:
                self.p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait(timeout=10)
        self._log.close()
        return self.log_path.read_text()


def latched_qos() -> QoSProfile:
    from rclpy.qos import DurabilityPolicy

    return QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)


def write_params(path: Path, **params) -> Path:
    # host_check off unless a test asks for it: these controllers run on the wall clock beside the test's other
    # processes, and whether this host holds 500 Hz is a fact about the host, not a behaviour under test (the check
    # itself is tested in test/controller/test_controller_host.py)
    params.setdefault("host_check", False)
    path.write_text(yaml.safe_dump({"/**": {"ros__parameters": params}}))
    return path


class Probe:
    """The test's own DDS participant, spun in a thread."""

    def __init__(self, env: dict) -> None:
        before = set(os.listdir("/proc/self/task"))
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=int(env["ROS_DOMAIN_ID"]))
        self.node = rclpy.create_node("probe", context=self.ctx)
        deep = QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE)
        rel = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self.lock = threading.Lock()
        self.cmds: list[tuple[float, np.ndarray]] = []
        self.states: list[tuple[float, list[str], np.ndarray]] = []
        self.diags: list[tuple[float, str, dict]] = []
        self.diag_cmds: list[int] = []  # in step with diags: the commands received when it arrived
        # header stamps (s, system clock), in step with states / diags: the two nodes' own times for the sample
        self.state_stamps: list[float] = []
        self.diag_stamps: list[float] = []
        n = self.node
        self.cmd_sub = n.create_subscription(Float64MultiArray, "joint_commands", self._on_cmd, deep)
        n.create_subscription(JointState, "joint_states", self._on_state, deep)
        # the controller's status (JSON, typed values); the name diags stays from when it was /diagnostics
        n.create_subscription(String, "/controller/status", self._on_status, QoSProfile(depth=100))
        self.health: list[tuple[int, str, dict]] = []  # the controller's /diagnostics: (level, message, values)
        n.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, QoSProfile(depth=100))
        self.goal_status: GoalStatusArray | None = None
        n.create_subscription(GoalStatusArray, "/controller/goal_status", self._on_goal_status, latched_qos())
        self.markers: MarkerArray | None = None
        n.create_subscription(MarkerArray, "/controller/markers", self._on_markers, rel)
        self.obstacles = n.create_publisher(PoseArray, "obstacles", rel)
        self.goal = n.create_publisher(PoseStamped, "goal_pose", rel)
        self.garbage_states = n.create_publisher(JointState, "joint_states", rel)
        self.stop_client = n.create_client(Trigger, "/controller/stop")
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(n)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()
        time.sleep(0.05)
        # the controller runs SCHED_FIFO (loop_priority); so do this probe's receiving threads (DDS, spin) when
        # permitted, so that on a loaded machine the measuring side is not the one that falls behind
        try:
            for tid in set(os.listdir("/proc/self/task")) - before:
                os.sched_setscheduler(int(tid), os.SCHED_FIFO, os.sched_param(20))
        except (AttributeError, OSError):
            pass

    def _spin(self) -> None:
        while self.ctx.ok():
            try:
                self.executor.spin_once(timeout_sec=0.05)
            except Exception:  # noqa: BLE001 - shutting down
                return

    def _on_cmd(self, msg) -> None:
        with self.lock:
            self.cmds.append((time.monotonic(), np.array(msg.data, dtype=float)))

    def _on_state(self, msg) -> None:
        with self.lock:
            self.states.append((time.monotonic(), list(msg.name), np.array(msg.position, dtype=float)))
            self.state_stamps.append(msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec)

    def _on_markers(self, msg) -> None:
        self.markers = msg

    def _on_status(self, msg) -> None:
        d = json.loads(msg.data)
        with self.lock:
            self.diags.append((time.monotonic(), d["state"] + (f": {d['reason']}" if d["reason"] else ""), d))
            self.diag_cmds.append(len(self.cmds))
            self.diag_stamps.append(d["stamp"])

    def _on_diag(self, msg) -> None:
        for st in msg.status:
            if st.name == "cts_ros: controller":
                with self.lock:
                    self.health.append((st.level[0] if isinstance(st.level, bytes) else int(st.level), st.message,
                                        {kv.key: kv.value for kv in st.values}))

    def _on_goal_status(self, msg) -> None:
        self.goal_status = msg

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)
        self.thread.join(timeout=5)

    # --- helpers ----------------------------------------------------------------------------------------
    def diag(self) -> dict:
        with self.lock:
            return dict(self.diags[-1][2]) if self.diags else {}

    def wait(self, pred, timeout: float, what: str, proc: Proc | None = None) -> None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if pred():
                return
            if proc is not None and not proc.alive():
                raise AssertionError(f"process died while waiting for {what}:\n{proc.stop()[-3000:]}")
            time.sleep(0.05)
        raise AssertionError(f"timed out after {timeout:g} s waiting for {what}; last diagnostics: {self.diag()}")

    def wait_state(self, states: tuple[str, ...], timeout: float, proc: Proc | None = None) -> dict:
        self.wait(lambda: self.diag().get("state") in states, timeout, f"state in {states}", proc)
        return self.diag()

    def tick_deficit(self) -> int | None:
        """The controller's ticks (its latest diagnostics) minus the commands received here when that message
        arrived: constant (the ticks before the first valid state, give or take the commands in flight) while
        the controller publishes one command per tick and none is lost on the way."""
        with self.lock:
            if not self.diags:
                return None
            return int(self.diags[-1][2]["ticks"]) - self.diag_cmds[-1]

    def settled_tick_deficit(self, samples: int = 5, timeout: float = 30.0) -> int:
        """tick_deficit over the next ``samples`` diagnostics, their median: a baseline that one sample read
        while this probe lags behind the command stream (or the diagnostics lag) does not move."""
        with self.lock:
            k = len(self.diags)
        self.wait(lambda: len(self.diags) >= k + samples, timeout, f"{samples} diagnostics")
        with self.lock:
            got = [int(v["ticks"]) - c for (_, _, v), c in zip(self.diags[k:k + samples], self.diag_cmds[k:])]
        return int(np.median(got))

    def wait_fresh_diag(self, timeout: float = 10.0) -> dict:
        """A diagnostics message published after this call (so it reflects what was sent before)."""
        with self.lock:
            n = len(self.diags)
        self.wait(lambda: len(self.diags) >= n + 2, timeout, "fresh diagnostics")
        return self.diag()

    def send_obstacles(self, poses: list[tuple[tuple, tuple]], frame: str = "wam_base") -> None:
        msg = PoseArray()
        msg.header.frame_id = frame
        for p, q in poses:
            pose = Pose()
            pose.position.x, pose.position.y, pose.position.z = (float(v) for v in p)
            pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = (float(v) for v in q)
            msg.poses.append(pose)
        self.obstacles.publish(msg)

    def send_goal(self, p, q=(1.0, 0.0, 0.0, 0.0), frame: str = "wam_base") -> None:
        msg = PoseStamped()
        msg.header.frame_id = frame
        msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (float(v) for v in p)
        o = msg.pose.orientation
        o.x, o.y, o.z, o.w = (float(v) for v in q)
        self.goal.publish(msg)

    def commands(self) -> np.ndarray:
        with self.lock:
            return np.array([c for _, c in self.cmds]) if self.cmds else np.zeros((0, 7))


def assert_safe(cmds: np.ndarray, robot, max_step, first: np.ndarray | None = None) -> None:
    """Every command finite, within the joint limits, no step above max_step (one for all joints or one per
    joint); the first = the measured q."""
    assert len(cmds), "no commands"
    assert cmds.shape[1] == robot.n
    assert np.all(np.isfinite(cmds)), "non-finite command"
    assert np.all(cmds >= robot.lower - 1e-12) and np.all(cmds <= robot.upper + 1e-12), "joint limit violated"
    max_step = np.broadcast_to(np.asarray(max_step, dtype=float), (robot.n,))
    excess = np.abs(np.diff(cmds, axis=0)) - max_step if len(cmds) > 1 else np.zeros((1, robot.n))
    i, j = np.unravel_index(int(np.argmax(excess)), excess.shape)
    assert excess.max() <= 1e-9, f"step {excess[i, j] + max_step[j]:.3g} > {max_step[j]:.3g} on joint {j + 1} at {i}"
    if first is not None:
        assert np.allclose(cmds[0], first, atol=1e-12, rtol=0), f"first command {cmds[0]} != measured {first}"


def assert_one_command_per_tick(probe: Probe, deficit0: int, ctl: Proc, timeout: float = 120.0) -> None:
    """Since ``deficit0`` (Probe.settled_tick_deficit) was read, the controller published one command per tick of its
    own counter: never more commands received than ticks counted, and ticks minus commands received returns to
    ``deficit0`` (within the commands in flight; polled, so a probe that lags behind the stream may catch up).
    A tick without a command, or a tick with two, moves it for good."""
    with probe.lock:
        n = len(probe.cmds)
    d = probe.wait_fresh_diag()  # published after n commands were received here
    assert n <= int(d["ticks"]) + 1, f"{n} commands received, but the controller counted {d['ticks']} ticks"
    end = time.monotonic() + timeout
    deficit = probe.tick_deficit()
    while abs(deficit - deficit0) > COMMANDS_IN_FLIGHT:
        assert time.monotonic() < end, (f"ticks - commands received went from {deficit0} to {deficit}: not one "
                                        f"command per tick; last diagnostics {probe.diag()}")
        assert ctl.alive(), ctl.stop()[-3000:]
        time.sleep(0.1)
        deficit = probe.tick_deficit()


def wait_matched(probe: Probe, ctl: Proc) -> None:
    """The controller is up (its diagnostics arrive) and this probe's command subscription is matched with its
    publisher, so no command can be published before the probe listens."""
    probe.wait(lambda: probe.diag().get("state") == "waiting_for_state", START_TIMEOUT, "waiting_for_state", ctl)
    probe.wait(lambda: probe.node.count_publishers("/joint_commands") > 0 and probe.cmd_sub.get_publisher_count() > 0,
               START_TIMEOUT, "joint_commands matched", ctl)


def quat_xyzw(R: np.ndarray) -> tuple:
    import pinocchio as pin

    q = pin.Quaternion(R)
    return (q.x, q.y, q.z, q.w)


# --- fixtures --------------------------------------------------------------------------------------------
@pytest.fixture
def ros(request, tmp_path, monkeypatch):
    env = node_env(request)
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    monkeypatch.setenv("ROS_DOMAIN_ID", env["ROS_DOMAIN_ID"])
    procs: list[Proc] = []
    probe = Probe(env)

    def start(exe: str, *ros_args: str) -> Proc:
        p = Proc(env, exe, list(ros_args), tmp_path / f"{exe}_{len(procs)}.log")
        procs.append(p)
        return p

    yield env, probe, start, tmp_path
    probe.close()
    for p in procs:
        p.stop()


@pytest.fixture(scope="module")
def idle_pair(request, tmp_path_factory):
    """A controller (one sphere obstacle) and an ideal arm, shared by the bad-input tests of this module."""
    env = node_env(request)
    tmp = tmp_path_factory.mktemp("idle_pair")
    mp = pytest.MonkeyPatch()  # this process's DDS environment, for the module's probe (undone at teardown)
    mp.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    mp.setenv("ROS_DOMAIN_ID", env["ROS_DOMAIN_ID"])
    q0 = [0.0, 0.6, 0.0, 1.8, 0.0, 0.3, 0.0]
    params = write_params(tmp / "c.yaml", rate_hz=RATE, max_joint_velocity=MAX_VEL, state_timeout=0.5,
                          max_tracking_error=LOAD_TOLERANT_TRACKING,
                          obstacle_shapes=["{shape: sphere, radius: 0.05}"], task_speed=0.2,
                          lookahead="paper", lookahead_steps=200)
    ctl = Proc(env, "controller", ["--params-file", str(params)], tmp / "controller.log")
    probe = Probe(env)
    wait_matched(probe, ctl)
    arm = Proc(env, "ideal_arm", ["-p", "initial_positions:=" + str(q0)], tmp / "arm.log")
    probe.wait(lambda: probe.diag().get("state") == "idle" and len(probe.cmds) > 0, START_TIMEOUT,
               "controller idle with commands", ctl)
    yield env, probe, ctl, arm, np.array(q0)
    probe.close()
    ctl.stop()
    arm.stop()
    mp.undo()


# --- start-up --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("arg, word", [("rate_hz:=-5.0", "rate_hz"), ("method:=magic", "method"),
                                       ("obstacle_shapes:=['{shape: blob}']", "obstacle_shapes")])
def test_bad_parameter_stops_at_startup_with_one_line_reason(request, arg, word):
    env = node_env(request)
    exe = conftest.resolve_executable("cts_ros", "controller", env)
    out = subprocess.run([str(exe), "--ros-args", "-p", arg], env=env, capture_output=True, text=True,
                         timeout=START_TIMEOUT)
    assert out.returncode == 2, out.stdout + out.stderr
    lines = [ln for ln in out.stderr.splitlines() if "bad parameter" in ln]
    assert len(lines) == 1 and word in lines[0], out.stderr


def test_no_command_before_a_valid_state_then_first_command_is_measured(ros):
    env, probe, start, tmp = ros
    cfg = share_dir(env) / "config" / "controller.yaml"
    assert cfg.is_file()
    ctl = start("controller", "--params-file", str(cfg))  # the shipped parameters, unchanged
    wait_matched(probe, ctl)
    garbage = [(WAM, [0.1] * 6 + [math.nan]), (WAM, [0.1] * 6), (WAM[:6] + ["nope"], [0.1] * 7),
               (WAM, [0.1] * 6 + [math.inf])]
    sent = 0
    end = time.monotonic() + 3.0
    while time.monotonic() < end:
        names, pos = garbage[sent % len(garbage)]
        msg = JointState(name=names, position=[float(p) for p in pos])
        msg.header.stamp = probe.node.get_clock().now().to_msg()
        probe.garbage_states.publish(msg)
        sent += 1
        time.sleep(0.02)
    d = probe.wait_fresh_diag()
    assert d["state"] == "waiting_for_state"
    assert int(d["rejected_joint_states"]) > 0
    assert len(probe.cmds) == 0, "a command was published before a valid joint state"
    q0 = [0.1, -0.4, 0.2, 1.5, -0.3, 0.2, 0.1]
    start("ideal_arm", "-p", f"initial_positions:={q0}")
    probe.wait(lambda: len(probe.cmds) > 20, START_TIMEOUT, "commands after the first valid state", ctl)
    robot = load_robot("wam7")
    shipped = yaml.safe_load(cfg.read_text())["/**"]["ros__parameters"]
    assert_safe(probe.commands(), robot, np.asarray(shipped["max_joint_velocity"]) / RATE, first=np.array(q0))
    log = ctl.stop()
    warnings = [ln for ln in log.splitlines() if "joint_states ignored" in ln]
    assert 1 <= len(warnings) < sent / 4, f"{len(warnings)} warnings for {sent} bad messages (not throttled?)"


def test_first_command_outside_the_limits_is_brought_in_and_reported_once(ros):
    """The WAM's home pose rests J4 = 3.13 past the model's 3.1 limit: the first command is the measured position,
    then J4 is brought inside at its velocity limit, one max step per tick (never in one jump), said in
    diagnostics and in one log line."""
    env, probe, start, tmp = ros
    params = write_params(tmp / "c.yaml", rate_hz=RATE, state_timeout=0.5, obstacle_shapes=[])
    ctl = start("controller", "--params-file", str(params))
    wait_matched(probe, ctl)
    home = [0.0, -2.0, 0.0, 3.13, 0.0, 0.0, 0.0]
    start("ideal_arm", "-p", f"initial_positions:={home}")
    n_in = int(np.ceil(0.03 / (MAX_VEL / RATE) - 1e-9))          # ticks to bring J4 in at max_joint_velocity
    probe.wait(lambda: len(probe.cmds) > n_in + 20 and probe.diag().get("state") == "idle", START_TIMEOUT,
               "commands after the first state", ctl)
    cmds = probe.commands()
    assert np.array_equal(cmds[0], np.array(home)), cmds[0]       # the measurement itself: no jump
    j4 = cmds[: n_in + 1, 3]
    assert np.all(np.diff(j4) < 0) and np.all(np.abs(np.diff(j4)) <= MAX_VEL / RATE + 1e-12), j4
    assert np.all(cmds[n_in:, 3] == 3.1), cmds[n_in:, 3]
    d = probe.wait_fresh_diag()
    assert float(d["first_command_clip"]) == pytest.approx(0.03)
    assert d["reason"].startswith("measured position outside the joint limits by 0.03 rad"), d
    assert f"over {n_in} ticks" in d["reason"], d
    probe.wait(lambda: "outside the joint limits" in ctl.log_path.read_text(), 30.0, "the report's log line", ctl)
    n = len(probe.cmds)  # then 500 more ticks, in which a repeated report would be logged
    probe.wait(lambda: len(probe.cmds) > n + 500, 60.0, "500 more commands", ctl)
    log = ctl.stop()
    assert len([ln for ln in log.splitlines() if "outside the joint limits" in ln]) == 1, log[-3000:]
    assert_safe(cmds[n_in:], load_robot("wam7"), MAX_VEL / RATE)


def test_arm_not_following_the_commands_aborts_the_task(ros):
    """The arm's driver rejects every command (say the pendant is not activated): its joint states stay where
    the arm is. The controller must not run the task on its own commands and report done: once the commands are
    max_tracking_error ahead of the measured arm it aborts the task (fault, with the reason) and holds; it does
    not take a new goal while the arm lags. This test is that arm: it publishes the same joint state at 200 Hz."""
    env, probe, start, tmp = ros
    params = write_params(tmp / "c.yaml", rate_hz=RATE, state_timeout=0.5, obstacle_shapes=[],
                          max_joint_velocity=DRIVER_VEL.tolist(), task_speed=0.2)
    ctl = start("controller", "--params-file", str(params))
    wait_matched(probe, ctl)
    q0 = [0.0, 0.6, 0.0, 1.8, 0.0, 0.3, 0.0]
    running = threading.Event()
    running.set()

    def frozen_arm() -> None:
        msg = JointState(name=WAM, position=[float(x) for x in q0])
        while running.is_set():
            msg.header.stamp = probe.node.get_clock().now().to_msg()
            probe.garbage_states.publish(msg)
            time.sleep(0.005)

    arm = threading.Thread(target=frozen_arm, daemon=True)
    arm.start()
    try:
        probe.wait_state(("idle",), START_TIMEOUT, ctl)
        robot = load_robot("wam7")
        tip = robot.tip_pose(np.array(q0))
        probe.send_goal(tip.translation + np.array([0.0, -0.3, 0.0]), quat_xyzw(tip.rotation))
        d = probe.wait_state(("fault", "done", "no_solution"), TASK_TIMEOUT, ctl)
        assert d["state"] == "fault" and "not following" in d["reason"], d
        assert int(d["goals_accepted"]) == 1 and d["goal_reached"] is False
        n = len(probe.cmds)
        probe.wait(lambda: len(probe.cmds) > n + 200, 30.0, "held commands", ctl)
        cmds = probe.commands()
        held = cmds[n:]
        assert np.all(held == held[0]), "commands moved after the abort"
        lead = np.max(np.abs(cmds - np.array(q0)), axis=1)
        limit = float(d["max_tracking_error"])
        assert limit == 0.1  # the default
        assert limit < lead.max() <= limit + DRIVER_VEL.max() / RATE + 1e-9, lead.max()  # never further ahead
        # a new goal is refused while the arm is that far from the command
        before = int(probe.diag()["rejected_goals"])
        probe.send_goal(tip.translation + np.array([0.0, 0.0, -0.1]), quat_xyzw(tip.rotation))
        probe.wait(lambda: int(probe.diag().get("rejected_goals", 0)) > before, 30.0, "goal rejection", ctl)
        assert "not following" in probe.diag()["goal_rejection"]
        assert probe.wait_fresh_diag()["state"] == "fault"
        assert_safe(cmds, robot, DRIVER_VEL / RATE, first=np.array(q0))
    finally:
        running.clear()
        arm.join(timeout=5)
    log = ctl.stop()
    assert len([ln for ln in log.splitlines() if "not following" in ln and "ERROR" in ln]) == 1, log[-3000:]


def test_stale_joint_states_fault_then_recover(ros):
    env, probe, start, tmp = ros
    params = write_params(tmp / "c.yaml", rate_hz=RATE, state_timeout=0.2, obstacle_shapes=[])
    ctl = start("controller", "--params-file", str(params))
    arm = start("ideal_arm")
    probe.wait_state(("idle",), START_TIMEOUT, ctl)
    arm.signal(signal.SIGSTOP)  # the arm goes silent
    probe.wait_state(("fault",), 30.0, ctl)
    n = len(probe.cmds)
    probe.wait(lambda: len(probe.cmds) > n + 50, 30.0, "held commands during the fault", ctl)
    held = probe.commands()[n:]
    assert np.all(held == held[0]), "commands moved during a fault"
    assert "older than state_timeout" in probe.diag()["reason"]
    arm.signal(signal.SIGCONT)
    probe.wait_state(("idle",), 30.0, ctl)
    assert_safe(probe.commands(), load_robot("wam7"), MAX_VEL / RATE)


# --- the paper's WAM set-ups over topics -----------------------------------------------------------------
@pytest.mark.parametrize("scenario", ["wam_one_pole", "wam_two_poles"])
def test_wam_scenario_reaches_goal_without_collision(ros, scenario):
    env, probe, start, tmp = ros
    sc = load_scenario(scenario)
    # the line starts at the tip pose of the measured start configuration (IK'd by the scenario)
    dist = float(np.linalg.norm(sc.goal.translation - sc.robot.tip_pose(sc.q0).translation))
    knobs = {k: v for k, v in sc.params.__dict__.items() if k not in ("dt",)}
    params = write_params(
        tmp / "c.yaml", robot="wam7", rate_hz=RATE, max_joint_velocity=DRIVER_VEL.tolist(), state_timeout=1.0,
        max_tracking_error=LOAD_TOLERANT_TRACKING,
        obstacle_shapes=[yaml.safe_dump(o.shape_dict(), default_flow_style=True).strip() for o in sc.obstacles],
        task_speed=dist * RATE / sc.steps,  # the scenario's step count: one tick per step
        task_timing="paper",  # the scenario's own timing (goal_pose's default, smooth, ramps: more steps)
        **knobs)
    ctl = start("controller", "--params-file", str(params))
    wait_matched(probe, ctl)  # so that this probe sees the very first command
    start("ideal_arm", "-p", f"start_scenario:={scenario}")
    probe.wait_state(("idle",), START_TIMEOUT, ctl)
    poses = [(tuple(o.position), quat_xyzw(o.rotation)) for o in sc.obstacles]
    probe.send_obstacles(poses)
    probe.wait(lambda: probe.diag().get("obstacle_version") == 1, 30.0, "obstacles applied", ctl)
    deficit0 = probe.settled_tick_deficit()  # ticks - commands received, before the task
    probe.send_goal(sc.goal.translation, quat_xyzw(sc.goal.rotation))
    probe.wait_state(("tracking", "self_motion"), 30.0, ctl)
    d = probe.diag()
    assert int(d["task_steps"]) == sc.steps
    assert float(d["rate_hz"]) == RATE  # the controller says it runs at the rate configured
    with probe.lock:
        i_start = len(probe.diags) - 1
    ticks_start, step_start = int(d["ticks"]), int(d["task_step"])
    # keep streaming the same obstacle poses, as a tracker would: the plan must not be disturbed by repeats
    end = time.monotonic() + TASK_TIMEOUT
    counts: list[int] = []  # commands received, sampled while the task runs
    while time.monotonic() < end and probe.diag().get("state") in ("tracking", "self_motion"):
        probe.send_obstacles(poses)
        with probe.lock:
            counts.append(len(probe.cmds))
        time.sleep(0.1)
        assert ctl.alive(), ctl.stop()[-3000:]
    d = probe.wait_fresh_diag()
    with probe.lock:
        seen = [m for _, m, _ in probe.diags]
    seen = [m for i, m in enumerate(seen) if i == 0 or m != seen[i - 1]]
    assert d["state"] == "done", f"task did not finish: {d}; states seen: {seen[-20:]}"
    # one command per tick while the task runs (holds while it plans ahead included): commands kept coming,
    # the task took a tick per step at least (by the controller's own tick counter), and the commands received
    # here agree with that counter
    assert counts[-1] > counts[0], "no command while the task ran"
    with probe.lock:
        ticks_done = next(int(v["ticks"]) for _, _, v in probe.diags[i_start:] if v["state"] == "done")
    assert ticks_done - ticks_start >= sc.steps - step_start, (ticks_start, step_start, ticks_done, sc.steps)
    assert_one_command_per_tick(probe, deficit0, ctl)
    # end-effector at the goal, computed here from the joint states seen
    robot = load_robot("wam7")
    with probe.lock:
        states = [(t, n, p) for t, n, p in probe.states if n == WAM]
    q_last = states[-1][2]
    e_p, e_o = error_norms("pose", sc.goal, robot.tip_pose(q_last))
    assert e_p <= sc.tolerance[0] and e_o <= sc.tolerance[1], (e_p, e_o)
    assert d["goal_reached"] is True
    # clearance, computed here from every distinct joint state seen (and swept between them)
    field = DistanceField(robot, sc.obstacles)
    qs = np.array([p for _, _, p in states])
    qs = qs[np.concatenate([[True], np.any(np.diff(qs, axis=0) != 0, axis=1)])]
    hstars = np.array([field.hstar(q) for q in qs])
    assert hstars.min() > 0.0, f"clearance {hstars.min():.4f}"
    for a, b, h in zip(qs[:-1], qs[1:], hstars[:-1]):
        hit, _, _ = field.swept_collision(a, b, h)
        assert not hit
    # self motion was engaged, as the diagnostics said
    with probe.lock:
        seen = {m.split(":")[0] for _, m, _ in probe.diags}
        periods = max(int(v.get("self_motion_periods", 0)) for _, _, v in probe.diags)
    assert "self_motion" in seen or periods > 0
    assert periods >= 1
    assert int(d["decision_latency_max_ticks"]) >= 0  # the decision latency is measured in ticks
    cmds = probe.commands()
    assert_safe(cmds, robot, DRIVER_VEL / RATE, first=sc.q0)
    assert np.isfinite(float(d["hstar"]))
    with probe.lock:
        te = max(float(v.get("tracking_error_max", "nan")) for _, _, v in probe.diags)
    peak = np.max(np.abs(np.diff(cmds, axis=0)), axis=0) * RATE
    print(f"\n{scenario}: peak joint speed / driver limit {np.round(peak / DRIVER_VEL, 3).tolist()}, final tip "
          f"error {e_p:.2e} m {e_o:.2e} rad, largest tracking error {te:.4f} rad, filtered commands "
          f"{d['commands_filtered']}")


def test_obstacle_moved_during_self_motion_is_used_and_the_decision_rechecked(ros):
    """Issue #3: "A new obstacles message is used from the next tick on. A self-motion decision made against an
    older obstacle set is checked again." The paper's one-pole task; once the arm is in a self-motion period
    (its decision was planned ahead against the first obstacle set), the pole moves 1 cm. Checked here: the node
    takes the new set (obstacle_version), rolls the running self motion out again against it (rechecks), its
    H* from then on is the distance to the moved pole (computed here from the joint states), the arm stays clear
    of the pole where it was at each moment (both computed here from the joint states), and the task finishes."""
    env, probe, start, tmp = ros
    sc = load_scenario("wam_one_pole")
    dist = float(np.linalg.norm(sc.goal.translation - sc.robot.tip_pose(sc.q0).translation))
    knobs = {k: v for k, v in sc.params.__dict__.items() if k not in ("dt",)}
    params = write_params(
        tmp / "c.yaml", robot="wam7", rate_hz=RATE, max_joint_velocity=DRIVER_VEL.tolist(), state_timeout=1.0,
        max_tracking_error=LOAD_TOLERANT_TRACKING,
        obstacle_shapes=[yaml.safe_dump(o.shape_dict(), default_flow_style=True).strip() for o in sc.obstacles],
        task_speed=dist * RATE / sc.steps, task_timing="paper", **knobs)
    ctl = start("controller", "--params-file", str(params))
    wait_matched(probe, ctl)
    start("ideal_arm", "-p", "start_scenario:=wam_one_pole")
    probe.wait_state(("idle",), START_TIMEOUT, ctl)
    (pole,) = sc.obstacles
    moved = Obstacle(pole.shape, pole.position + np.array([0.0, 0.01, 0.0]), pole.rotation.copy(), pole.radius,
                     pole.length, pole.size)
    first, second = ([(tuple(o.position), quat_xyzw(o.rotation))] for o in (pole, moved))
    probe.send_obstacles(first)
    probe.wait(lambda: probe.diag().get("obstacle_version") == 1, 30.0, "the first obstacle set", ctl)
    probe.send_goal(sc.goal.translation, quat_xyzw(sc.goal.rotation))

    def fresh_self_motion() -> bool:  # in a self-motion period now (not a stale sample of one that has ended)
        with probe.lock:
            if not probe.diags:
                return False
            (_, _, d), stamp = probe.diags[-1], probe.diag_stamps[-1]
        return d.get("state") == "self_motion" and time.time() - stamp < 0.2

    probe.wait(fresh_self_motion, TASK_TIMEOUT, "a self-motion period", ctl)
    d = probe.diag()
    assert int(d["rechecks"]) == 0 and int(d["self_motion_periods"]) >= 1, d
    t_move = time.time()
    probe.send_obstacles(second)
    probe.wait(lambda: probe.diag().get("obstacle_version") == 2, 30.0, "the moved pole applied", ctl)
    d = probe.diag()
    assert d["state"] in ("self_motion", "tracking"), d
    end = time.monotonic() + TASK_TIMEOUT
    while time.monotonic() < end and probe.diag().get("state") not in ("done", "no_solution"):
        probe.send_obstacles(second)  # a tracker repeats the pose
        time.sleep(0.1)
        assert ctl.alive(), ctl.stop()[-3000:]
    d = probe.wait_fresh_diag()
    with probe.lock:
        seen = [m for _, m, _ in probe.diags]
    seen = [m for i, m in enumerate(seen) if i == 0 or m != seen[i - 1]]
    # the running self motion, decided against the first set, was rolled out again against the moved pole
    assert int(d["rechecks"]) >= 1, (d, seen[-20:])
    assert d["obstacle_version"] == 2, "a repeat of the same pose made a new obstacle set"
    assert d["state"] == "done" and d["goal_reached"] is True, d
    robot = load_robot("wam7")
    with probe.lock:
        states = [(stamp, p) for stamp, (_, n, p) in zip(probe.state_stamps, probe.states) if n == WAM]
        diags = [(stamp, v) for stamp, (_, _, v) in zip(probe.diag_stamps, probe.diags)]
    old_field, new_field = DistanceField(robot, [pole]), DistanceField(robot, [moved])
    # clear of the pole where it was: the original until the move was sent, the moved one from then on
    before = [p for stamp, p in states if stamp < t_move]
    after = [p for stamp, p in states if stamp >= t_move]
    assert before and after
    for field, qs in ((old_field, before), (new_field, after)):
        qs = np.array(qs)
        qs = qs[np.concatenate([[True], np.any(np.diff(qs, axis=0) != 0, axis=1)])]
        hstars = np.array([field.hstar(q) for q in qs])
        assert hstars.min() > 0.0, f"clearance {hstars.min():.4f}"
        for a, b, h in zip(qs[:-1], qs[1:], hstars[:-1]):
            assert not field.swept_collision(a, b, h)[0]
    # the node's own H* after the move is the distance to the moved pole (not to the old one): each moving
    # diagnostics sample against the joint state stamped closest to it
    stamps = np.array([stamp for stamp, _ in states])
    checked = 0
    for stamp, v in diags:
        if v.get("obstacle_version") != 2 or v.get("state") not in ("tracking", "self_motion"):
            continue
        i = int(np.argmin(np.abs(stamps - stamp)))
        if abs(stamps[i] - stamp) > 0.005:
            continue
        q = states[i][1]
        h_new, h_old = new_field.hstar(q), old_field.hstar(q)
        if abs(h_new - h_old) < 0.003:
            continue  # here the move hardly changes H*: this sample cannot tell the two sets apart
        checked += 1
        assert abs(float(v["hstar"]) - h_new) < abs(float(v["hstar"]) - h_old), (v["hstar"], h_new, h_old)
    assert checked >= 3, f"only {checked} diagnostics samples told the two obstacle sets apart"
    assert_safe(probe.commands(), robot, DRIVER_VEL / RATE, first=sc.q0)


def test_start_task_runs_the_scenario_task(ros):
    """start_task: the scenario's own task (its steps, knobs and obstacles) as soon as a joint state arrives."""
    env, probe, start, tmp = ros
    sc = load_scenario("planar_point")
    rate, vmax = 1.0 / sc.params.dt, float(np.min(sc.robot.velocity_limit))
    ctl = start("controller", "-p", "start_task:=planar_point", "-p", "robot:=planar4", "-p", f"rate_hz:={rate}",
                "-p", f"max_joint_velocity:={vmax}", "-p", "state_timeout:=1.0", "-p", "max_tracking_error:=1.0")
    wait_matched(probe, ctl)
    start("ideal_arm", "-p", "start_scenario:=planar_point", "-p", f"rate_hz:={rate}")
    probe.wait(lambda: int(probe.diag().get("task_steps", 0)) == sc.steps, START_TIMEOUT, "the scenario's task",
               ctl)
    d = probe.wait_state(("done", "no_solution"), TASK_TIMEOUT, ctl)
    assert d["state"] == "done", d
    assert int(d["self_motion_periods"]) > 0 and d["method"] == "cts"
    robot = load_robot("planar4")
    assert_safe(probe.commands(), robot, vmax / rate, first=sc.q0)
    field = DistanceField(robot, sc.obstacles)
    with probe.lock:
        qs = [p for _, n, p in probe.states if len(p) == robot.n]
    assert min(field.hstar(q) for q in qs) > 0.0


# --- bad input on a running controller (shared pair) --------------------------------------------------------
def test_idle_controller_publishes_one_command_per_tick(idle_pair):
    """Idle, the controller goes on publishing (the held command), one per tick of its own loop at the rate_hz
    configured: checked on counts (its diagnostics' tick counter against the commands received here), never on
    the wall clock."""
    env, probe, ctl, arm, q0 = idle_pair
    d = probe.wait_fresh_diag()
    assert float(d["rate_hz"]) == RATE and d["state"] == "idle", d
    deficit0 = probe.settled_tick_deficit()
    with probe.lock:
        n0 = len(probe.cmds)
    # commands keep coming: 5 s of them at rate_hz, however long a slow host takes for it
    n_more = int(5 * RATE)
    probe.wait(lambda: len(probe.cmds) >= n0 + n_more, 300.0, f"{n_more} more commands", ctl)
    assert_one_command_per_tick(probe, deficit0, ctl)
    assert_safe(probe.commands(), load_robot("wam7"), MAX_VEL / RATE, first=q0)


def test_bad_obstacles_rejected_previous_set_kept(idle_pair):
    env, probe, ctl, arm, q0 = idle_pair
    good = [((0.8, 0.8, 0.3), (0.0, 0.0, 0.0, 1.0))]
    probe.send_obstacles(good)
    probe.wait(lambda: int(probe.diag().get("obstacle_version", 0)) >= 1, 30.0, "obstacles applied", ctl)
    d0 = probe.wait_fresh_diag()
    version, rejected = int(d0["obstacle_version"]), int(d0["rejected_obstacles"])
    probe.send_obstacles([((math.nan, 0.8, 0.3), (0.0, 0.0, 0.0, 1.0))])
    probe.send_obstacles(good * 2)  # count does not match obstacle_shapes
    probe.send_obstacles([((0.3, 0.3, 0.3), (0.0, 0.0, 0.0, 0.0))])  # zero quaternion
    probe.send_obstacles([((0.3, 0.3, 0.3), (0.0, 0.0, 0.0, 1.0))], frame="world")
    probe.wait(lambda: int(probe.diag().get("rejected_obstacles", 0)) >= rejected + 4, 30.0, "4 rejections", ctl)
    d = probe.wait_fresh_diag()
    assert int(d["obstacle_version"]) == version, "a rejected obstacle message replaced the set"
    assert d["state"] == "idle"
    # a valid one is used again
    probe.send_obstacles([((0.8, -0.8, 0.3), (0.0, 0.0, 0.0, 1.0))])
    probe.wait(lambda: int(probe.diag().get("obstacle_version", 0)) == version + 1, 30.0, "new set", ctl)


def test_markers_show_obstacles_clearance_and_path(idle_pair):
    env, probe, ctl, arm, q0 = idle_pair
    probe.send_obstacles([((0.5, 0.3, 0.4), (0.0, 0.0, 0.0, 1.0))])

    def shown() -> bool:
        m = probe.markers
        if m is None:
            return False
        obs = [x for x in m.markers if x.ns == "obstacles"]
        return bool(obs) and abs(obs[0].pose.position.y - 0.3) < 1e-9

    probe.wait(shown, 30.0, "the obstacle in ~/markers", ctl)
    by_ns = {x.ns: x for x in probe.markers.markers}
    assert by_ns["obstacles"].scale.x == pytest.approx(0.1)  # sphere radius 0.05
    assert by_ns["obstacles"].header.frame_id == "wam_base"
    seg = by_ns["clearance"]
    assert len(seg.points) == 2 * 7 and len(seg.colors) == len(seg.points)  # a segment per link
    assert "task_path" in by_ns


@pytest.mark.parametrize("goal, frame, word", [
    ((math.nan, 0.0, 0.5), "wam_base", "finite"),
    ((0.5, 0.0, 0.5), "world", "frame"),
    ((3.0, 0.0, 0.5), "wam_base", "reach"),
])
def test_bad_goal_rejected_with_reason(idle_pair, goal, frame, word):
    env, probe, ctl, arm, q0 = idle_pair
    probe.wait_state(("idle", "done"), 60.0, ctl)
    before = int(probe.diag()["rejected_goals"])
    n = len(probe.cmds)
    probe.send_goal(goal, frame=frame)
    probe.wait(lambda: int(probe.diag().get("rejected_goals", 0)) > before, 60.0, "goal rejection", ctl)
    d = probe.diag()
    assert word in d["goal_rejection"], d["goal_rejection"]
    assert d["state"] in ("idle", "done")
    held = probe.commands()[n:]
    assert np.all(held == held[0]), "the arm moved after a rejected goal"


def test_stop_service_cancels_and_holds(idle_pair):
    env, probe, ctl, arm, q0 = idle_pair
    probe.wait_state(("idle", "done"), 60.0, ctl)
    robot = load_robot("wam7")
    tip = robot.tip_pose(probe.commands()[-1])
    target = tip.translation + np.array([0.0, 0.0, -0.15])
    probe.send_goal(target, quat_xyzw(tip.rotation))
    probe.wait_state(("tracking", "self_motion"), 60.0, ctl)
    assert probe.stop_client.wait_for_service(timeout_sec=30.0)
    fut = probe.stop_client.call_async(Trigger.Request())
    probe.wait(fut.done, 30.0, "stop response", ctl)
    assert fut.result().success
    probe.wait_state(("idle",), 30.0, ctl)
    n = len(probe.cmds)
    probe.wait(lambda: len(probe.cmds) > n + 100, 30.0, "commands after stop", ctl)
    held = probe.commands()[n:]
    assert np.all(held == held[0]), "the arm moved after ~/stop"
    assert_safe(probe.commands(), robot, MAX_VEL / RATE, first=q0)


# --- property: random garbage on all three inputs ---------------------------------------------------------
floats = hs.one_of(hs.floats(-2.0, 2.0), hs.just(math.nan), hs.just(math.inf), hs.just(-math.inf),
                   hs.floats(allow_nan=True, allow_infinity=True))
vec3 = hs.tuples(floats, floats, floats)
quat = hs.one_of(hs.tuples(floats, floats, floats, floats), hs.just((0.0, 0.0, 0.0, 1.0)),
                 hs.just((1.0, 0.0, 0.0, 0.0)))
names = hs.one_of(hs.just(WAM), hs.lists(hs.sampled_from(WAM + ["x", "wam_j9", ""]), max_size=9),
                  hs.permutations(WAM))
state_msg = hs.tuples(hs.just("state"), names, hs.lists(floats, max_size=9))
obstacle_msg = hs.tuples(hs.just("obstacles"), hs.lists(hs.tuples(vec3, quat), max_size=3),
                         hs.sampled_from(["wam_base", "", "world"]))
# goals near the arm's workspace are often reachable: they start tasks, which the garbage then disturbs
goal_msg = hs.tuples(hs.just("goal"), hs.one_of(vec3, hs.tuples(hs.floats(-0.6, 0.6), hs.floats(-0.6, 0.6),
                                                                  hs.floats(0.0, 0.9))),
                     quat, hs.sampled_from(["wam_base", "wam_base", "", "world"]))
garbage = hs.lists(hs.one_of(state_msg, obstacle_msg, goal_msg), min_size=1, max_size=6)


@settings(max_examples=40, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(batch=garbage)
# reachable goals among the garbage, whatever the generated examples (derandomize seeds them from this function's
# source): tasks are started and then disturbed (test_after_garbage_still_alive_and_publishing counts them)
@example(batch=[("obstacles", [((0.8, 0.8, 0.3), (0.0, 0.0, 0.0, 1.0))], "wam_base"),
                ("goal", (0.4, 0.1, 0.5), (0.0, 0.0, 0.0, 1.0), "wam_base"),
                ("obstacles", [((math.nan, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))], "wam_base")])
@example(batch=[("obstacles", [((0.8, -0.8, 0.3), (0.0, 0.0, 0.0, 1.0))], "wam_base"),
                ("goal", (0.3, -0.2, 0.6), (1.0, 0.0, 0.0, 0.0), "wam_base"),
                ("goal", (0.5, 0.0, 0.5), (0.0, 0.0, 0.0, 1.0), "world")])
def test_random_garbage_never_produces_an_unsafe_command(idle_pair, batch):
    env, probe, ctl, arm, q0 = idle_pair
    for item in batch:
        if item[0] == "state":
            _, nm, pos = item
            msg = JointState(name=list(nm), position=[float(p) for p in pos])
            probe.garbage_states.publish(msg)
        elif item[0] == "obstacles":
            _, poses, frame = item
            probe.send_obstacles(poses, frame=frame)
        else:
            _, p, q, frame = item
            probe.send_goal(p, q, frame=frame)
        time.sleep(0.01)
    n = len(probe.cmds)  # commands computed after the batch are among those checked
    probe.wait(lambda: len(probe.cmds) > n + 25, 30.0, "commands after the batch", ctl)
    assert ctl.alive(), ctl.stop()[-3000:]
    assert_safe(probe.commands(), load_robot("wam7"), MAX_VEL / RATE, first=q0)


def test_after_garbage_still_alive_and_publishing(idle_pair):
    env, probe, ctl, arm, q0 = idle_pair
    n = len(probe.cmds)
    probe.wait(lambda: len(probe.cmds) > n + 100, 30.0, "commands", ctl)
    d = probe.wait_fresh_diag()
    assert d["state"] in ("idle", "tracking", "self_motion", "done", "no_solution")
    # the garbage did start tasks (some random goals were reachable), so motion was exercised under garbage
    assert int(d["goals_accepted"]) >= 2 and int(d["rejected_goals"]) > 0
    assert_safe(probe.commands(), load_robot("wam7"), MAX_VEL / RATE, first=q0)
