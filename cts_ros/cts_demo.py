"""``cts_demo``: the whole stack on one machine: CTS controller + WAM driver + simulated WAM, end to end.

    cts_demo [wam_one_pole|wam_two_poles|SCENARIO.yaml] [--method M] [--out DIR] [--no-record] [--bus vcan0 --sim]
             [--set NODE.NAME=VALUE ...] [--no-realtime] [--timeout S] [--startup-timeout S]

Starts ``controller`` (config/controller.yaml, ``start_task`` = the scenario) and ``wam_driver`` (config/wam.yaml;
``can_interface: sim``: the simulated WAM as the driver's bus backend; with ``--bus vcan0 --sim``: SocketCAN, and
``fake_wam`` as its own process on that bus) as separate processes, resolved like ``ros2 run`` (ament index
prefix + lib/cts_ros/<exe>), with the node list and parameters of ``cts_ros.stack.stack_nodes`` (the same as
launch/cts_wam.launch.py). Every process gets ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and the demo's own
ROS_DOMAIN_ID. The arm starts at the WAM home pose; the controller first approaches the scenario's start
(diagnostics ``phase: approach``), then runs the task.

The demo node publishes the scenario's ``obstacles``, records ``joint_states``, ``joint_commands``,
``/diagnostics`` (and a rosbag2 of them, unless --no-record), waits for the controller's ``done`` (or
``no_solution``, a fault, a child exiting, the timeout), stops every process (SIGINT, then SIGTERM/SIGKILL after
a grace period), prints a summary and writes PNG plots into DIR. Exit status 0 only if the task succeeded
without collision.

A failure names the part and the reason (``failed part:`` in the summary). A driver fault (e.g. the simulated arm
silenced through the driver's ``~/sim/silence`` service, or ``fake_wam`` killed) ends the run: the demo keeps
listening for FAULT_WATCH_S and reports whether any joint state stamped after the fault still arrived.
``--set NODE.NAME=VALUE`` overrides one parameter of one node (``fake_wam``: its option ``--name``), e.g.
``--set controller.k=0.03``. The stack runs on simulated time (the simulation is the clock, every node on its
/clock, in lockstep): a slow host needs no other rate, it only takes longer; the summary gives the real-time factor
and the CPU each process spent per simulated second. A changed rate must be set on both nodes.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import random
import shutil
import signal
import struct
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .stack import NodeSpec, apply_sets, command_line, params_yaml, stack_nodes, without_realtime

GOAL_TOL = (0.01, 0.02)  # m, rad: the measured final tip against the goal (controller.yaml's goal tolerances)
GRACE_S = 5.0
SETTLE_S = 20.0  # s to wait after `done` for the measured arm to reach the last command
SETTLE_TOL = 0.002  # rad
ARM_ACTIVE_TIMEOUT_S = 120.0  # default --startup-timeout: fake_wam ready, then the arm active
FAULT_WATCH_S = 2.0  # simulated s of listening after a driver fault: no joint state stamped after it may arrive
DRIVER_VERDICT_S = 10.0  # s (at least) to wait for the driver's fault after the simulated arm (fake_wam) died
# s (wall) to see the driver's watchdog hold after the controller died (command_timeout 0.3 s of simulated time,
# which starts once the driver's lockstep sees the controller's publisher gone: DDS's lease, up to ~20 s after a kill)
HOLD_CONFIRM_S = 90.0
FAULT_PERSIST_S = 3.0  # a controller `fault` (stale joint states) lasting this long ends the run
PLOT_DT = 0.02  # s, the plots' time grid
CTL_STATUS = "cts_ros: controller"
DRV_STATUS = "wam_driver: driver"
TOPICS = {"joint_states": "sensor_msgs/msg/JointState", "joint_commands": "std_msgs/msg/Float64MultiArray",
          "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray", "obstacles": "geometry_msgs/msg/PoseArray"}


# --- child processes -----------------------------------------------------------------------------------------
class Child:
    def __init__(self, spec: NodeSpec, cmd: list[str], env: dict, log: Path) -> None:
        self.spec, self.name, self.log = spec, spec.name, log
        self._fh = open(log, "w")
        # own session: a terminal's Ctrl-C reaches the demo only, which stops the children in order
        self.rt = "normal scheduling"
        prio = spec.rt_priority
        if prio > 0:
            try:  # threads inherit it: set in the demo before the exec, undone in the demo at once
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
                self.rt = f"SCHED_FIFO {prio}"
            except (AttributeError, OSError) as exc:
                self.rt = f"normal scheduling (SCHED_FIFO {prio} not permitted: {exc})"
                prio = 0
        try:
            self.p = subprocess.Popen(cmd, env=env, stdout=self._fh, stderr=subprocess.STDOUT,
                                      start_new_session=True)
        finally:
            if prio > 0:
                os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))

    def alive(self) -> bool:
        return self.p.poll() is None

    def tail(self, n: int = 8) -> str:
        try:
            lines = self.log.read_text(errors="replace").splitlines()
        except OSError:
            return ""
        return "\n".join("    " + s for s in lines[-n:])

    def stop(self, grace: float = GRACE_S) -> str:
        """SIGINT, then SIGTERM, then SIGKILL (the whole process group: the controller's decision worker)."""
        how = "exited"
        for sig, wait in ((signal.SIGINT, grace), (signal.SIGTERM, 2.0), (signal.SIGKILL, 2.0)):
            if not self.alive():
                break
            how = sig.name
            try:
                os.killpg(self.p.pid, sig) if sig == signal.SIGKILL else self.p.send_signal(sig)
            except ProcessLookupError:
                break
            try:
                self.p.wait(timeout=wait)
            except subprocess.TimeoutExpired:
                continue
        if how == "SIGINT" or how == "exited":
            try:  # leftovers of the group (worker processes) once the leader is gone
                os.killpg(self.p.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
        self._fh.close()
        return how


def package_dirs() -> tuple[Path, Path]:
    """(lib/cts_ros, share/cts_ros) of the installed package, as ``ros2 run`` finds them."""
    from ament_index_python.packages import PackageNotFoundError, get_package_prefix, get_package_share_directory

    try:
        prefix = Path(get_package_prefix("cts_ros"))
        share = Path(get_package_share_directory("cts_ros"))
    except PackageNotFoundError:
        raise SystemExit("cts_demo: package cts_ros is not in the ament index: build it with colcon and "
                         "`. install/setup.bash` first") from None
    return prefix / "lib" / "cts_ros", share


# --- the demo node -------------------------------------------------------------------------------------------
@dataclass
class Recording:
    raw: dict[str, list[tuple[int, bytes]]] = field(default_factory=lambda: {t: [] for t in TOPICS})
    ctl: list[tuple[float, dict]] = field(default_factory=list)  # (t, controller diagnostics key values)
    drv: list[tuple[float, dict]] = field(default_factory=list)
    t0: float = 0.0  # monotonic s at the demo's start
    wall0: float = 0.0  # the same instant, wall clock


def _kv(status) -> dict:
    return {v.key: v.value for v in status.values}


def _num(d: dict, key: str, default: float = math.nan) -> float:
    try:
        return float(d.get(key, default))
    except (TypeError, ValueError):
        return default


class DemoNode:
    def __init__(self, scenario, t0: float) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import Pose, PoseArray
        from rclpy.node import Node
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rclpy.serialization import deserialize_message, serialize_message
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray

        from .nodes.controller import _quat_xyzw

        # the stack runs on the simulation's clock: so does the demo. Its time axis is simulated time, stamped
        # messages placed on it by their header stamps, not by when a (possibly backlogged) queue delivered them;
        # its "now" is the newest stamp it has seen (joint states at every tick, diagnostics while the driver
        # reports a fault). That costs nothing per message; following /clock (use_sim_time) would put a 500 Hz
        # callback into the recorder's process, the stack's third busiest
        self.node = Node("cts_demo")
        self._sim_ns = 0
        self.rec = Recording()
        self.t0 = 0.0
        self.wall0 = 0.0
        self.rec.wall0 = self.wall0
        self.rec.t0 = self.t0
        self._deser, self._ser, self._Diag = deserialize_message, serialize_message, DiagnosticArray
        deep = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        for topic, typ in (("joint_states", JointState), ("joint_commands", Float64MultiArray)):
            self.node.create_subscription(typ, topic, self._recorder(topic), deep, raw=True)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag,
                                      QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE), raw=True)
        self.obs_pub = self.node.create_publisher(PoseArray, "obstacles",
                                                  QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
        # the scenario's obstacles, shape centres in the base frame, by index of the controller's obstacle_shapes
        self.obstacles = PoseArray()
        self.obstacles.header.frame_id = scenario.robot.base_frame
        for o in scenario.obstacles:
            p = Pose()
            p.position.x, p.position.y, p.position.z = (float(x) for x in o.position)
            p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = _quat_xyzw(o.rotation)
            self.obstacles.poses.append(p)
        self.node.create_timer(0.5, self.publish_obstacles)
        self.cost = CostMeter(self)

    def now_ns(self) -> int:
        """Simulated time, ns: the newest stamp seen (0 before the first)."""
        return self._sim_ns

    def sim_now(self) -> float:
        return self._sim_ns * 1e-9

    def publish_obstacles(self) -> None:
        ns = self._sim_ns
        self.obstacles.header.stamp.sec, self.obstacles.header.stamp.nanosec = ns // 10**9, ns % 10**9
        self.obs_pub.publish(self.obstacles)
        self.rec.raw["obstacles"].append((ns, self._ser(self.obstacles)))

    def _recorder(self, topic: str):
        buf = self.rec.raw[topic]
        if topic != "joint_states":   # unstamped (joint_commands): placed at the newest stamp seen
            return lambda data: buf.append((self._sim_ns, bytes(data)))
        le, be = struct.Struct("<iI").unpack_from, struct.Struct(">iI").unpack_from

        def record(data: bytes) -> None:
            # the header stamp straight from the CDR bytes (4-byte encapsulation, its byte 1 the endianness,
            # then sec, nanosec)
            sec, nsec = (le if data[1] & 1 else be)(data, 4)
            ns = sec * 10**9 + nsec
            if ns > self._sim_ns:
                self._sim_ns = ns
            buf.append((ns, bytes(data)))
        return record

    def _on_diag(self, data: bytes) -> None:
        msg = self._deser(data, self._Diag)
        stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        ns = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        if ns > self._sim_ns:
            self._sim_ns = ns
        now = self.now_ns()
        self.rec.raw["/diagnostics"].append((now, bytes(data)))
        t = (stamp - self.wall0) if stamp > 0 else now * 1e-9 - self.t0
        for st in msg.status:
            if st.name == CTL_STATUS:
                self.rec.ctl.append((t, _kv(st)))
            elif st.name == DRV_STATUS:
                self.rec.drv.append((t, {**_kv(st), "message": st.message}))


# --- what the stack costs ------------------------------------------------------------------------------------
_CLK_TCK = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


def _descendants(pid: int) -> list[int]:
    """pid's child processes, recursively (Linux /proc; [] where it is not there)."""
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        try:
            tasks = os.listdir(f"/proc/{p}/task")
        except OSError:
            continue
        for tid in tasks:
            try:
                kids = [int(x) for x in Path(f"/proc/{p}/task/{tid}/children").read_text().split()]
            except (OSError, ValueError):
                continue
            out += kids
            todo += kids
    return out


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of one process (nan if it is gone)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / _CLK_TCK
    except (OSError, IndexError, ValueError):
        return math.nan


class CostMeter:
    """CPU seconds per second of simulated time, per process of the stack, and the real-time factor (simulated
    seconds per wall second), over a window of the run (from the controller's first diagnostics to the end)."""

    def __init__(self, demo: "DemoNode") -> None:
        self.demo = demo
        self._start: dict | None = None
        self._end: dict | None = None

    def _sample(self, children: list["Child"]) -> dict:
        cpu: dict[str, float] = {}
        for c in children:
            if c.name == "controller":
                cpu["controller"] = _cpu_s(c.p.pid)
                # the decision worker is the controller's child process
                cpu["decision_worker"] = sum(_cpu_s(k) for k in _descendants(c.p.pid)) or 0.0
            else:
                key = "wam_driver_with_simulation" if c.name == "wam_driver" else c.name
                cpu[key] = _cpu_s(c.p.pid) + sum(_cpu_s(k) for k in _descendants(c.p.pid))
        t = os.times()
        cpu["recorder"] = t.user + t.system  # this process: the recorder and supervisor
        return {"cpu": cpu, "sim": self.demo.sim_now(), "wall": time.monotonic()}

    def start(self, children: list["Child"]) -> None:
        if self._start is None:
            self._start = self._sample(children)

    def stop(self, children: list["Child"]) -> None:
        if self._start is not None and self._end is None:
            self._end = self._sample(children)

    def figures(self) -> dict:
        if self._start is None or self._end is None:
            return {}
        a, b = self._start, self._end
        sim, wall = b["sim"] - a["sim"], b["wall"] - a["wall"]
        out: dict = {"sim_seconds": sim, "wall_seconds": wall,
                     "real_time_factor": sim / wall if wall > 0 else math.nan}
        out["cpu_per_sim_second"] = {k: (b["cpu"][k] - a["cpu"].get(k, 0.0)) / sim if sim > 0 else math.nan
                                     for k in b["cpu"]}
        return out


# --- analysis ------------------------------------------------------------------------------------------------
@dataclass
class Outcome:
    ok: bool
    why: str
    part: str = ""  # which process / part failed: controller, wam_driver, fake_wam, ...


def _series(rec: Recording, t0: float, names: list[str]):
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    ts, qs = [], []
    idx = None
    for t, data in rec.raw["joint_states"]:
        m = deserialize_message(data, JointState)
        if idx is None or len(m.name) != len(idx[1]):
            try:
                idx = ([list(m.name).index(n) for n in names], list(m.name))
            except ValueError:
                continue
        stamp = m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec
        ts.append((stamp - rec.wall0) if stamp > 0 else t * 1e-9 - t0)
        qs.append(np.asarray(m.position, dtype=float)[idx[0]])
    tc, qc = [], []
    for t, data in rec.raw["joint_commands"]:
        m = deserialize_message(data, Float64MultiArray)
        if len(m.data) == len(names):
            tc.append(t * 1e-9 - t0)
            qc.append(np.asarray(m.data, dtype=float))
    return (np.array(ts), np.array(qs).reshape(-1, len(names)), np.array(tc), np.array(qc).reshape(-1, len(names)))


def _phase_window(ctl: list[tuple[float, dict]]) -> tuple[float, float]:
    """(start, end) in s of the scenario's task proper (after the approach)."""
    start = next((t for t, d in ctl if d.get("phase") == "task"), math.nan)
    end = next((t for t, d in ctl if d.get("state") in ("done", "no_solution") and t >= start), math.inf) \
        if math.isfinite(start) else math.nan
    return start, end


def _self_motion_periods(ctl: list[tuple[float, dict]]) -> list[dict]:
    """Consecutive diagnostics in `self_motion`, with their behaviour (1 or 2), in seconds."""
    out: list[dict] = []
    for t, d in ctl:
        if d.get("state") == "self_motion":
            b = int(_num(d, "behavior", 0))
            if out and out[-1]["open"] and out[-1]["behavior"] == b:
                out[-1]["t_end"] = t
            else:
                out.append({"t_start": t, "t_end": t, "behavior": b, "open": True})
        elif out:
            out[-1]["open"] = False
    return out


def _task_error(robot, scenario, q: np.ndarray) -> tuple[float, float]:
    """Max deviation of the measured tip from the straight task line (m) and from its interpolated orientation
    (rad), over the rows of q."""
    import pinocchio as pin

    p0, p1 = scenario.start.translation, scenario.goal.translation
    R0, R1 = scenario.start.rotation, scenario.goal.rotation
    w = pin.log3(R0.T @ R1)
    seg = p1 - p0
    L2 = float(seg @ seg) or 1.0
    ep = eo = 0.0
    for qi in q:
        tip = robot.tip_pose(qi)
        s = float(np.clip((tip.translation - p0) @ seg / L2, 0.0, 1.0))
        ep = max(ep, float(np.linalg.norm(tip.translation - (p0 + s * seg))))
        Rr = R0 @ pin.exp3(s * w)
        eo = max(eo, float(np.linalg.norm(pin.log3(Rr.T @ tip.rotation))))
    return ep, eo


def analyse(rec: Recording, t0: float, scenario, out: Path, plots: bool = True) -> dict:
    from .core.distance import DistanceField

    robot = scenario.robot
    names = list(robot.joint_names)
    ts, qs, tc, qc = _series(rec, t0, names)
    field_ = DistanceField(robot, scenario.obstacles)
    res: dict = {"joint_states": len(ts), "joint_commands": len(tc)}
    if len(ts) == 0:
        return res
    # clearance from what the arm reported, by the demo itself (not the controller's word)
    h = np.array([field_.hstar(q) for q in qs])
    res["min_clearance"] = float(np.min(h))
    res["min_clearance_t"] = float(ts[int(np.argmin(h))])
    t_task, t_end = _phase_window(rec.ctl)
    res["task_start_s"], res["task_end_s"] = t_task, t_end
    if math.isfinite(t_task):
        sel = (ts >= t_task) & (ts <= (t_end if math.isfinite(t_end) else ts[-1]))
        if sel.any():
            res["max_position_error"], res["max_orientation_error"] = _task_error(robot, scenario, qs[sel])
            res["min_clearance_task"] = float(np.min(h[sel]))
        for key, tt in (("command_rate_hz", tc), ("state_rate_hz", ts)):
            w = tt[(tt >= t_task) & (tt <= (t_end if math.isfinite(t_end) else tt[-1] if len(tt) else 0))]
            res[key] = (len(w) - 1) / (w[-1] - w[0]) if len(w) > 2 and w[-1] > w[0] else math.nan
    # where the arm really ended (the controller's goal_reached is about its own commands)
    import pinocchio as pin

    tip = robot.tip_pose(qs[-1])
    res["measured_final_position_error"] = float(np.linalg.norm(tip.translation - scenario.goal.translation))
    res["measured_final_orientation_error"] = float(np.linalg.norm(pin.log3(scenario.goal.rotation.T @ tip.rotation)))
    last = rec.ctl[-1][1] if rec.ctl else {}
    res["final_state"] = last.get("state", "?")
    res["final_reason"] = last.get("reason", "")
    res["goal_reached"] = last.get("goal_reached") == "true"
    res["final_position_error"] = _num(last, "position_error")
    res["final_orientation_error"] = _num(last, "orientation_error")
    res["self_motion_periods"] = int(_num(last, "self_motion_periods", 0))
    periods = _self_motion_periods(rec.ctl)
    res["periods"] = [(round(p["t_start"], 2), round(p["t_end"], 2), p["behavior"]) for p in periods]
    ctl_vals = [d for _, d in rec.ctl if d.get("state") in ("tracking", "self_motion")]
    res["loop_period_mean_ms"] = float(np.nanmean([_num(d, "loop_period_mean_ms") for d in ctl_vals])) \
        if ctl_vals else math.nan
    res["loop_period_max_ms"] = max((_num(d, "loop_period_max_ms", 0.0) for d in ctl_vals), default=math.nan)
    res["loop_compute_max_ms"] = max((_num(d, "loop_compute_max_ms", 0.0) for d in ctl_vals), default=math.nan)
    for k in ("overruns", "skipped_ticks", "decision_wait_ticks", "rejected_obstacles", "commands_filtered"):
        res[k] = int(_num(last, k, 0))
    dl = rec.drv[-1][1] if rec.drv else {}
    res["driver_state"] = dl.get("state", "?")
    res["driver_rate_hz"] = float(np.nanmean([_num(d, "rate_measured_hz") for _, d in rec.drv[2:]] or [math.nan]))
    res["driver_cycle_p99_us"] = max((_num(d, "cycle_time_p99_us", 0.0) for _, d in rec.drv), default=math.nan)
    for k in ("rejected_commands", "missed_replies", "overruns"):
        res["driver_" + k] = int(_num(dl, k, 0))
    if plots:
        _plots(out, robot, scenario, field_, ts, qs, tc, qc, rec, periods, t_task, t_end)
    return res


def _plots(out: Path, robot, scenario, field_, ts, qs, tc, qc, rec, periods, t_task, t_end) -> None:
    from . import plots

    grid = np.arange(0.0, ts[-1], PLOT_DT)
    if len(grid) < 3:
        return
    qg = np.column_stack([np.interp(grid, ts, qs[:, j]) for j in range(qs.shape[1])])
    sm = [{"start": int(p["t_start"] / PLOT_DT), "end": int(p["t_end"] / PLOT_DT), "behavior": p["behavior"]}
          for p in periods]
    title = f"{scenario.name} through the full stack"
    d = np.array([field_.evaluate(q, "none").d for q in qg])
    plots.plot_distances(out / "distances.png", d, scenario.params.h_threshold, sm, title + ": d_i and H*",
                         x=grid, xlabel="time [s]")
    if rec.ctl:
        tt = np.array([t for t, _ in rec.ctl])
        # hold each diagnostics value until the next (10 Hz) onto the plot grid
        k = np.clip(np.searchsorted(tt, grid, side="right") - 1, 0, len(tt) - 1)
        gh = np.array([_num(rec.ctl[i][1], "gamma_h") for i in k])
        gs = np.array([_num(rec.ctl[i][1], "gamma_s") for i in k])
        moving = np.array([rec.ctl[i][1].get("state") in ("tracking", "self_motion")
                           and rec.ctl[i][1].get("phase") == "task" for i in k])
        gh[~moving] = np.nan
        gs[~moving] = np.nan
        plots.plot_indicators(out / "indicators.png", gh, gs, sm, title + ": Gamma_h, Gamma_s (task phase)",
                              x=grid, xlabel="time [s]")
    plots.plot_joints(out / "joints.png", qg, list(robot.joint_names), title + ": joints (approach, then task)",
                      q_cmd=qc if len(qc) else None, x=grid, x_cmd=tc if len(tc) else None, xlabel="time [s]")
    sel = (grid >= t_task) & (grid <= t_end) if math.isfinite(t_task) else np.ones(len(grid), bool)
    qt = qg[sel] if sel.sum() >= 2 else qg
    plots.plot_snapshots(out / "snapshots.png", robot, qt, scenario.obstacles, plots.tip_path(robot, qt),
                         title + ": task phase (measured)")


def write_bag(rec: Recording, path: Path) -> int:
    """rosbag2 (sqlite3, Jazzy types) of what was seen on the topics; replayable with `ros2 bag play`."""
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    n = 0
    if path.is_dir() and ((path / "metadata.yaml").exists() or not any(path.iterdir())):
        shutil.rmtree(path)  # an earlier run's bag in the same --out: replace it (rosbags never overwrites)
    with Writer(path, version=8) as w:
        for topic, typ in TOPICS.items():
            msgs = rec.raw[topic]
            if not msgs:
                continue
            conn = w.add_connection(topic, typ, typestore=store)
            for t, data in msgs:
                # reception time on the wall clock (what `ros2 bag` records); the bytes are rclpy's CDR as received
                w.write(conn, int(rec.wall0 * 1e9) + t - int(rec.t0 * 1e9), data)
                n += 1
    return n


def _fmt(x, unit: str = "", nd: int = 4) -> str:
    if isinstance(x, float):
        return "n/a" if not math.isfinite(x) else f"{x:.{nd}g}{unit}"
    return f"{x}{unit}"


def print_summary(res: dict, success: bool, why: str, out: Path, part: str = "") -> None:
    p = print
    p("\n=== cts_demo summary ===")
    p(f"success:              {'yes' if success else 'NO'} ({why})")
    if part and not success:
        p(f"failed part:          {part}")
    p(f"controller final:     {res.get('final_state')} {res.get('final_reason', '')}".rstrip())
    p(f"goal reached:         {res.get('goal_reached')} (final error {_fmt(res.get('final_position_error', math.nan), ' m')}, "
      f"{_fmt(res.get('final_orientation_error', math.nan), ' rad')})")
    p(f"measured final tip:   {_fmt(res.get('measured_final_position_error', math.nan), ' m')}, "
      f"{_fmt(res.get('measured_final_orientation_error', math.nan), ' rad')} from the goal (joint_states)")
    p(f"min clearance H*:     {_fmt(res.get('min_clearance', math.nan), ' m')} over the run, "
      f"{_fmt(res.get('min_clearance_task', math.nan), ' m')} in the task (from joint_states)")
    p(f"max task error:       {_fmt(res.get('max_position_error', math.nan), ' m')} off the line, "
      f"{_fmt(res.get('max_orientation_error', math.nan), ' rad')} (measured tip, task phase)")
    per = ", ".join(f"{a:.1f}-{b:.1f} s (behaviour {c})" for a, b, c in res.get("periods", []))
    p(f"self-motion periods:  {res.get('self_motion_periods', 0)}" + (f": {per}" if per else ""))
    p(f"phases:               approach until {_fmt(res.get('task_start_s', math.nan), ' s')}, task until "
      f"{_fmt(res.get('task_end_s', math.nan), ' s')}")
    p(f"control loop:         period mean {_fmt(res.get('loop_period_mean_ms', math.nan), ' ms')}, max "
      f"{_fmt(res.get('loop_period_max_ms', math.nan), ' ms')}, compute max {_fmt(res.get('loop_compute_max_ms', math.nan), ' ms')}, "
      f"overruns {res.get('overruns', 0)}, skipped {res.get('skipped_ticks', 0)}, decision waits "
      f"{res.get('decision_wait_ticks', 0)} ticks")
    p(f"topics (task phase):  joint_commands {_fmt(res.get('command_rate_hz', math.nan), ' Hz')}, joint_states "
      f"{_fmt(res.get('state_rate_hz', math.nan), ' Hz')} ({res.get('joint_commands', 0)} / {res.get('joint_states', 0)} messages)")
    p(f"wam_driver:           {res.get('driver_state')}, {_fmt(res.get('driver_rate_hz', math.nan), ' Hz')}, cycle p99 "
      f"{_fmt(res.get('driver_cycle_p99_us', math.nan), ' us')}, rejected commands {res.get('driver_rejected_commands', 0)}, "
      f"missed replies {res.get('driver_missed_replies', 0)}")
    if "real_time_factor" in res:
        cpu = ", ".join(f"{k} {v:.3g}" for k, v in res.get("cpu_per_sim_second", {}).items())
        p(f"simulated time:       real-time factor {_fmt(res['real_time_factor'], '', 3)} "
          f"({_fmt(res['sim_seconds'], ' s', 4)} simulated in {_fmt(res['wall_seconds'], ' s', 4)} wall)")
        p(f"CPU per simulated s:  {cpu}")
    p(f"inputs refused:       obstacles {res.get('rejected_obstacles', 0)} (controller), commands "
      f"{res.get('driver_rejected_commands', 0)} (wam_driver)")
    p(f"output:               {out}")


# --- main ----------------------------------------------------------------------------------------------------
def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="cts_demo", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scenario", nargs="?", default="wam_one_pole",
                    help="wam_one_pole (default), wam_two_poles, or a scenario YAML path")
    ap.add_argument("--method", default=None,
                    help="cts (default), gradient_projection, gradient_projection_threshold, obstacle_priority")
    ap.add_argument("--out", type=Path, default=None, help="output directory (default: cts_demo_<scenario>_<time>)")
    ap.add_argument("--no-record", action="store_true", help="do not write a rosbag2")
    ap.add_argument("--bus", default=None, help="a SocketCAN channel (e.g. vcan0) for fake_wam, with --sim; "
                                                "default: the driver's in-process simulated bus")
    ap.add_argument("--sim", action="store_true",
                    help="with --bus: start fake_wam (the simulated arm) on that bus. Required: a bus name alone "
                         "never starts a simulator, and fake_wam refuses a bus where an arm already answers")
    ap.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID (default: random 1-100)")
    ap.add_argument("--timeout", type=float, default=300.0, help="s until the run is given up (default 300)")
    ap.add_argument("--startup-timeout", type=float, default=ARM_ACTIVE_TIMEOUT_S,
                    help=f"s for fake_wam to come up, then for the arm to become active (default {ARM_ACTIVE_TIMEOUT_S:g})")
    ap.add_argument("--no-realtime", action="store_true",
                    help="every process on normal scheduling (no SCHED_FIFO driver / control loop): for an emulated "
                         "or very slow machine, where a busy real-time process starves the others")
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="NODE.NAME=VALUE",
                    help="override one parameter of one node (controller, wam_driver; fake_wam: its option "
                         "--name), VALUE in YAML; repeatable (e.g. controller.k=0.03)")
    ap.add_argument("--no-plots", action="store_true")
    return ap.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(sys.argv[1:] if argv is None else argv)
    return run(args)


def run(args: argparse.Namespace) -> int:
    from .core.scenario import ScenarioError, load_scenario
    from .core.strategy import METHODS

    if args.method and args.method not in METHODS:
        print(f"cts_demo: unknown method '{args.method}' (one of {', '.join(METHODS)})", file=sys.stderr)
        return 2
    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as exc:
        print(f"cts_demo: {exc}", file=sys.stderr)
        return 2
    out = args.out or Path(f"cts_demo_{scenario.name}_{time.strftime('%Y%m%d_%H%M%S')}")
    out.mkdir(parents=True, exist_ok=True)
    (out / "logs").mkdir(exist_ok=True)
    domain = args.domain_id if args.domain_id is not None else random.randint(1, 100)
    # this process and every child: DDS on this machine only, in a domain of the demo's own
    os.environ["ROS_DOMAIN_ID"] = str(domain)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    lib, share = package_dirs()
    try:
        if args.bus and not args.sim:
            # a bus name alone never starts a simulator (it could be a real arm's can0)
            raise ValueError(f"--bus {args.bus} needs --sim: cts_demo simulates the arm, and starts fake_wam on a "
                             "bus only when told so (a real arm: launch/cts_wam_real.launch.py)")
        specs = stack_nodes(args.scenario, args.method, args.bus, sim=True)
        if args.no_realtime:
            specs = without_realtime(specs)
        specs = apply_sets(specs, args.sets)
    except ValueError as exc:
        print(f"cts_demo: {exc}", file=sys.stderr)
        return 2
    for s in specs:
        if not (lib / s.executable).is_file():
            print(f"cts_demo: {lib / s.executable} not found (rebuild with colcon)", file=sys.stderr)
            return 2

    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    stop = {"signal": None}

    def on_signal(signum, _frame):
        stop["signal"] = signal.Signals(signum).name

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    rclpy.init(args=[], signal_handler_options=SignalHandlerOptions.NO)
    t0 = time.monotonic()
    demo = DemoNode(scenario, t0)
    ex = SingleThreadedExecutor()
    ex.add_node(demo.node)
    children: list[Child] = []
    print(f"cts_demo: {scenario.name}, method {args.method or 'cts'}, "
          f"{'bus ' + args.bus + ' with fake_wam' if args.bus else 'simulated pucks in the driver'}, "
          f"ROS_DOMAIN_ID={domain}, output {out}", flush=True)
    outcome = Outcome(False, "not started")
    try:
        for s in specs:
            over = None
            if s.ros and s.parameters:
                over = out / "logs" / f"{s.name}.params.yaml"
                over.write_text(params_yaml(s))
            cmd = command_line(s, lib, share, over)
            children.append(Child(s, cmd, env, out / "logs" / f"{s.name}.log"))
            print(f"  started {s.name} (pid {children[-1].p.pid}, {children[-1].rt}): {' '.join(cmd)}", flush=True)
            if s.name == "wam_driver":
                # the controller starts on an arm that is up and active: commands sent before the driver can
                # take them would let its integration run ahead of the arm
                wait_arm_active(ex, demo, children, stop, args.startup_timeout, t0)
            if s.name == "fake_wam":  # the driver looks for the pucks when it configures
                end = time.monotonic() + args.startup_timeout
                while "fake_wam: ready" not in children[-1].log.read_text(errors="replace"):
                    if not children[-1].alive() or time.monotonic() > end:
                        raise PartFailed("fake_wam", "fake_wam did not become ready:\n" + children[-1].tail())
                    if stop["signal"]:
                        raise RuntimeError(f"interrupted ({stop['signal']}) while waiting for fake_wam")
                    time.sleep(0.1)
        outcome = supervise(ex, demo, children, stop, args.timeout, t0, driver_verdict_wait(specs))
        demo.cost.stop(children)
    except PartFailed as exc:
        outcome = Outcome(False, exc.why, exc.part)
    except RuntimeError as exc:
        outcome = Outcome(False, str(exc))
    finally:
        # the controller first: the driver then holds the measured position (command_timeout), then the rest
        order = sorted(children, key=lambda c: c.name != "controller")
        for c in order:
            rc_before = c.p.poll()
            how = c.stop()
            if rc_before is None:
                print(f"  stopped {c.name} ({how}, exit {c.p.returncode})", flush=True)
        ex.shutdown(timeout_sec=1.0)
        demo.node.destroy_node()
        rclpy.try_shutdown()
    res = analyse(demo.rec, demo.rec.t0, scenario, out, plots=not args.no_plots)
    res.update(demo.cost.figures())
    clear = res.get("min_clearance", math.nan)
    collided = not (clear > scenario.params.collision_margin)
    arrived = (res.get("measured_final_position_error", math.inf) <= GOAL_TOL[0]
               and res.get("measured_final_orientation_error", math.inf) <= GOAL_TOL[1])
    success = outcome.ok and res.get("goal_reached", False) and arrived and not collided
    if not outcome.ok:
        why = outcome.why
    elif collided:
        why = f"collision: min clearance {_fmt(clear, ' m')}"
    elif not res.get("goal_reached", False):
        why = res.get("final_reason", "goal not reached")
    elif not arrived:
        why = (f"the controller finished, but the measured arm is "
               f"{_fmt(res.get('measured_final_position_error', math.nan), ' m')} from the goal")
    else:
        why = "goal reached without collision"
    if not args.no_record:
        try:
            n = write_bag(demo.rec, out / "rosbag")
            print(f"cts_demo: recorded {n} messages to {out / 'rosbag'}", flush=True)
        except Exception as exc:  # noqa: BLE001 - the run's result stands without its bag
            print(f"cts_demo: rosbag not written: {type(exc).__name__}: {exc}", file=sys.stderr)
    print_summary(res, success, why, out, outcome.part)
    write_summary(out / "summary.json", res, success, why, outcome.part, args)
    return 0 if success else 1


def write_summary(path: Path, res: dict, success: bool, why: str, part: str, args: argparse.Namespace) -> None:
    """The summary as JSON beside the plots (tools/results_table.py --full-stack reads it); nan -> null."""
    def clean(v):
        if isinstance(v, float) and not math.isfinite(v):
            return None
        if isinstance(v, (list, tuple)):
            return [clean(x) for x in v]
        if isinstance(v, (np.floating, np.integer, np.bool_)):
            return clean(v.item())
        return v
    data = {"scenario": args.scenario, "method": args.method or "", "bus": args.bus or "", "success": bool(success),
            "why": why, "failed_part": part or "", **{k: clean(v) for k, v in res.items()}}
    try:
        path.write_text(json.dumps(data, indent=1, default=str) + "\n")
    except OSError as exc:
        print(f"cts_demo: summary.json not written: {exc}", file=sys.stderr)


class PartFailed(RuntimeError):
    def __init__(self, part: str, why: str) -> None:
        super().__init__(why)
        self.part, self.why = part, why


def wait_arm_active(ex, demo: DemoNode, children: list[Child], stop: dict, timeout: float, t0: float) -> None:
    end = time.monotonic() + timeout
    while not (demo.rec.drv and demo.rec.drv[-1][1].get("arm_active") == "True"):
        ex.spin_once(timeout_sec=0.05)
        if stop["signal"]:
            raise RuntimeError(f"interrupted ({stop['signal']}) while waiting for the arm")
        for c in children:
            if not c.alive():
                raise PartFailed(c.name, f"{c.name} exited with code {c.p.returncode} while waiting for the arm; "
                                         f"its last output:\n{c.tail()}")
        d = demo.rec.drv[-1][1] if demo.rec.drv else {}
        if d.get("state") == "FAULT":
            raise PartFailed("wam_driver", f"wam_driver faulted: {d.get('fault') or d.get('message')}")
        if time.monotonic() > end:
            raise PartFailed("wam_driver", f"the arm did not become active within {timeout:g} s (wam_driver: "
                                           f"{d.get('state', 'no diagnostics')}, safety {d.get('safety_mode', '?')})")
    print(f"  [{demo.sim_now():6.1f} s] wam_driver: arm active", flush=True)   # simulated time, as the others


def wait_settled(ex, demo: DemoNode, t_done: float, timeout: float, tol: float = SETTLE_TOL) -> bool:
    """After `done` (diagnostics stamped t_done): keep recording until a joint state stamped a second later has
    arrived and sits on the final command (the arm lags its commands; a loaded machine delays the topics)."""
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    end = time.monotonic() + timeout
    while time.monotonic() < end:
        for _ in range(4):
            ex.spin_once(timeout_sec=0.05)
        js, cmds = demo.rec.raw["joint_states"], demo.rec.raw["joint_commands"]
        if not js or len(cmds) < 2:
            continue
        m = deserialize_message(js[-1][1], JointState)
        if m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec - demo.wall0 < t_done + 1.0:
            continue
        q = np.asarray(m.position, dtype=float)
        c = np.asarray(deserialize_message(cmds[-1][1], Float64MultiArray).data, dtype=float)
        c_prev = np.asarray(deserialize_message(cmds[-2][1], Float64MultiArray).data, dtype=float)
        if q.shape == c.shape and np.array_equal(c, c_prev) and np.max(np.abs(q - c)) <= tol:
            return True
    return False


def confirm_hold(ex, demo: DemoNode, wait: float = HOLD_CONFIRM_S) -> str:
    """With the controller gone, the driver's watchdog must hold the measured position: wait for its word."""
    end = time.monotonic() + wait
    n0 = len(demo.rec.drv)
    while time.monotonic() < end:
        ex.spin_once(timeout_sec=0.05)
        fresh = demo.rec.drv[n0:]
        if fresh and fresh[-1][1].get("watchdog_hold") == "True":
            return "wam_driver: holding the measured position (no command for command_timeout)"
    d = demo.rec.drv[-1][1] if demo.rec.drv else {}
    return f"wam_driver: hold NOT confirmed within {wait:g} s (state {d.get('state', '?')})"


def _js_stamp(data: bytes) -> float:
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState

    m = deserialize_message(data, JointState)
    return m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec


def _first_fault(demo: DemoNode) -> tuple[float, dict] | None:
    return next(((t, d) for t, d in demo.rec.drv if d.get("state") == "FAULT"), None)


def driver_fault_report(ex, demo: DemoNode, t_diag: float, d: dict, wait: float = FAULT_WATCH_S) -> str:
    """The driver latched a fault: its reason, then `wait` s of listening: a faulted driver must publish no joint
    state measured after the fault (its diagnostics carry the instant its loop saw it, ``fault_stamp``)."""
    fault = d.get("fault") or d.get("message") or "?"
    stamp = _num(d, "fault_stamp")
    if not math.isfinite(stamp):
        stamp = demo.wall0 + t_diag  # an older driver: its first FAULT diagnostics, up to 1/diagnostics_rate late
    js = demo.rec.raw["joint_states"]
    n0 = len(js)
    # `wait` s of simulated time after the fault (the driver's clock runs on while it reports it), at most a minute
    end, end_wall = stamp + wait, time.monotonic() + 60.0
    while demo.sim_now() < end and time.monotonic() < end_wall:
        ex.spin_once(timeout_sec=0.05)
    # a backlogged queue delivers older states late: judge by their stamps, over what arrived around the fault
    late = sum(1 for _, data in js[max(0, n0 - 5000):] if _js_stamp(data) > stamp)
    why = f"wam_driver faulted: {fault}"
    if "position replies" in fault:
        why += "\n  -> the arm stopped answering the driver on the CAN bus; the driver zeroed the torque"
    if late:
        return why + f"\n  -> {late} joint_states stamped after the fault still arrived (they must stop)"
    return why + (f"\n  -> no joint_states stamped after the fault arrived ({len(js) - n0} messages of any stamp "
                  f"in {wait:g} s)")


def await_driver_fault(ex, demo: DemoNode, driver: Child | None, wait: float) -> tuple[float, dict] | None:
    end = time.monotonic() + wait
    while time.monotonic() < end:
        f = _first_fault(demo)
        if f is not None or driver is None or not driver.alive():
            return f
        ex.spin_once(timeout_sec=0.05)
    return _first_fault(demo)


def driver_verdict_wait(specs: list[NodeSpec]) -> float:
    """How long the driver may take to fault on a silent arm: max_missed_ticks periods, with a wide margin."""
    drv = next((s for s in specs if s.name == "wam_driver"), None)
    par = drv.parameters if drv is not None else {}
    try:
        ticks, rate = float(par.get("max_missed_ticks", 5)), float(par.get("rate_hz", 500.0))
        return max(DRIVER_VERDICT_S, 3.0 * ticks / rate)
    except (TypeError, ValueError, ZeroDivisionError):
        return DRIVER_VERDICT_S


def supervise(ex, demo: DemoNode, children: list[Child], stop: dict, timeout: float, t0: float,
              verdict_wait: float = DRIVER_VERDICT_S) -> Outcome:
    """Spin the demo node until the task ends, something fails, Ctrl-C, or the timeout."""
    last_line = ""
    fault_since = None
    drv_active = True  # wait_arm_active saw it active
    driver = next((c for c in children if c.name == "wam_driver"), None)
    while True:
        ex.spin_once(timeout_sec=0.05)
        now = time.monotonic() - t0
        if demo.rec.ctl:
            demo.cost.start(children)   # the stack is up: its running cost counts from here
        if stop["signal"]:
            return Outcome(False, f"interrupted ({stop['signal']})")
        for c in children:
            if not c.alive():
                why = f"{c.name} exited with code {c.p.returncode}; its last output:\n{c.tail()}"
                if c.name == "controller":
                    why += "\n" + confirm_hold(ex, demo)
                elif c.name == "fake_wam":
                    # the simulated arm is gone: the driver must notice (missing replies) and fault
                    print(f"  [{demo.sim_now():6.1f} s] fake_wam: exited with code {c.p.returncode}", flush=True)
                    why = "fake_wam (the simulated arm) " + why
                    f = await_driver_fault(ex, demo, driver, verdict_wait)
                    if f is not None:
                        why += "\n" + driver_fault_report(ex, demo, *f)
                    else:
                        d = demo.rec.drv[-1][1] if demo.rec.drv else {}
                        why += (f"\nwam_driver: NO fault reported within {verdict_wait:g} s "
                                f"(state {d.get('state', '?')})")
                return Outcome(False, why, c.name)
        if demo.rec.drv:
            d = demo.rec.drv[-1][1]
            if d.get("state") == "FAULT":
                print(f"  [{demo.sim_now():6.1f} s] wam_driver: FAULT ({d.get('fault') or d.get('message')})", flush=True)
                return Outcome(False, driver_fault_report(ex, demo, *_first_fault(demo)), "wam_driver")
            active = d.get("arm_active") == "True"
            if drv_active and not active:
                # the safety module dropped the arm to idle (heartbeat or velocity fault): commands are refused now
                return Outcome(False, f"wam_driver: the arm went inactive (safety {d.get('safety_mode', '?')}, "
                                      f"puck mode {d.get('puck1_mode', '?')}): it no longer takes commands",
                               "wam_driver")
            if active != drv_active:
                print(f"  [{demo.sim_now():6.1f} s] wam_driver: arm " + ("active" if active else
                      "not active (waiting for Shift+Activate on the pendant)"), flush=True)
                drv_active = active
        if demo.rec.ctl:
            t, d = demo.rec.ctl[-1]
            state, phase = d.get("state", "?"), d.get("phase", "")
            line = f"{state} {phase}".strip()
            if line != last_line:
                reason = d.get("reason", "")
                print(f"  [{t:6.1f} s] controller: {line}" + (f" ({reason})" if reason else ""), flush=True)
                last_line = line
            if state == "done":
                settled = wait_settled(ex, demo, t, SETTLE_S)
                return Outcome(True, d.get("reason", "done") + ("" if settled else
                               f"; the arm had not settled on the last command after {SETTLE_S:g} s"))
            if state == "no_solution":
                return Outcome(False, f"controller: no_solution: {d.get('reason', '')}", "controller")
            if state == "fault":
                fault_since = t if fault_since is None else fault_since
                if t - fault_since > FAULT_PERSIST_S:
                    # stale joint states: a faulted driver (whose word may come late) is the cause, not the controller
                    f = await_driver_fault(ex, demo, driver, 2.0)
                    if f is not None:
                        return Outcome(False, driver_fault_report(ex, demo, *f), "wam_driver")
                    return Outcome(False, f"controller fault for {t - fault_since:.1f} s: {d.get('reason', '')}",
                                   "controller")
            else:
                fault_since = None
        if now > timeout:
            return Outcome(False, f"timeout after {timeout:g} s (controller: {last_line or 'no diagnostics'})")


if __name__ == "__main__":
    sys.exit(main())
