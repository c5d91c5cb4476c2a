"""node_bench: the `controller` node against the `ideal_arm` test robot, timed (a script run by hand, not a test).

    node_bench [--rates 500 1000] [--duration 30] [--scenario wam_one_pole | --no-task] [--loop-priority 50]
               [--decision-worker process|thread] [-p NAME:=VALUE ...] [--json]

With --loop-priority > 0 (default 50) the controller, the arm (at loop priority - 5) and this process run
SCHED_FIFO, as a real set-up would; this process's DDS threads, which timestamp the commands' reception, at loop
priority + 5 (like a driver's, above the controller: a lower one would wait for the controller's own CPU time
and measure that), its Python threads at loop priority - 20; 0 measures plain scheduling. For each rate it
starts both executables as their own processes (resolved like `ros2 run`, else with `python -m`), on a
ROS_DOMAIN_ID of its own with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, keeps the controller busy
with the scenario's task (obstacles + goal_pose, back and forth, so the decision worker runs too), and reports:
- achieved command rate: the commands this process (a third DDS participant) received in the window;
- tick period p50/p99/max and the p99 period error |period - 1/rate| between consecutive commands, at three
  places: when the controller published them (the DDS source timestamps), when they reached this process (the
  DDS reception timestamps: what a subscribing driver sees; the headline figure) and when this process's Python
  callback ran (adds this process's own executor delay); plus the loop's own period max from its status;
- overruns: ticks that started later than one period (the loop's own count), slots skipped by resyncs, and
  commands that reached this process more than 1.5 periods after the previous one;
- joint_state -> command latency: the state's header stamp to the command built from it being published
  (the node's own measure, mean and max per status window, ``~/status``);
- Algorithm 2 decision latency in ticks and the ticks the loop held waiting for a decision; from new obstacle
  poses to a decision against them (``obstacle_to_decision_max_ticks``: with a scenario whose obstacles move,
  e.g. wam_one_pole_moving, ``obstacle_player`` runs as a third process and plays them at 30 Hz);
- the load average before and after (other processes on the machine share the cores).
Target on a 2-core machine: 500 Hz with zero overruns and p99 period error <= 0.5 ms.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from .. import names
from ..rt import set_fifo
from .common import diag_float, node_command, obstacle_poses

ARM_PRIORITY_BELOW = 5  # ideal_arm (the test robot, Python) at loop_priority - 5
BENCH_DDS_PRIORITY_ABOVE = 5  # this process's DDS threads at loop_priority + 5


def controller_params(rate: float, sc, loop_priority: int, decision_worker: str, extra: dict | None) -> dict:
    """The controller's parameters for one rate: the scenario's CTS knobs and obstacle shapes (``sc`` None: no
    task), its duration as the task speed, then ``extra`` (the -p overrides)."""
    import yaml

    # generous staleness and tracking bounds: a stall of the test arm on a loaded machine must show up as a
    # timing figure, not end the run as a safety fault
    params: dict = {"rate_hz": float(rate), "loop_priority": int(loop_priority), "state_timeout": 0.5,
                    "max_tracking_error": 0.6, "decision_worker": decision_worker}
    if sc is not None:
        knobs = {k: v for k, v in sc.params.__dict__.items() if k != "dt"}
        dist = float(np.linalg.norm(sc.goal.translation - sc.robot.tip_pose(sc.q0).translation))
        params.update(knobs, obstacle_shapes=[yaml.safe_dump(o.shape_dict(), default_flow_style=True).strip()
                                              for o in sc.obstacles],
                      task_speed=dist / (sc.steps * sc.params.dt),  # the scenario's duration in seconds
                      task_timing="paper")  # and its constant per-step velocity (as cts_sim runs it)
    else:
        params["obstacle_shapes"] = []
    params.update(extra or {})
    return params


class _Probe:
    """node_bench's own node (a third DDS participant): takes the commands' arrival stamps and the controller's
    status (``~/status``, typed JSON), publishes the obstacles and the goals; spun in a thread of its own."""

    def __init__(self, domain: int, sc) -> None:
        import rclpy
        from geometry_msgs.msg import PoseArray, PoseStamped
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from std_msgs.msg import Float64MultiArray, String

        self.sc = sc
        self.ctx = rclpy.Context()
        rclpy.init(args=[], context=self.ctx, domain_id=domain)  # not sys.argv: our -p NAME:=VALUE is no remap rule
        self.node = node = rclpy.create_node("node_bench", context=self.ctx)
        self.arrivals: list[tuple[float, float, float]] = []
        self.diags: list[dict] = []
        self.lock = threading.Lock()
        node.create_subscription(Float64MultiArray, names.JOINT_COMMANDS, self._on_cmd,
                                 QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE))
        node.create_subscription(String, names.CONTROLLER_STATUS_TOPIC, self._on_status, 100)
        self._PoseArray, self._PoseStamped = PoseArray, PoseStamped
        self.obs_pub = node.create_publisher(PoseArray, names.OBSTACLES, 10)
        self.goal_pub = node.create_publisher(PoseStamped, names.GOAL_POSE, 10)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(node)
        self.spin = threading.Thread(target=lambda: _spin(self.ex, self.ctx), daemon=True)
        self.spin.start()

    def _on_cmd(self, _msg, info) -> None:
        t = time.monotonic()
        with self.lock:  # (callback time, published, received): the DDS stamps are system-clock nanoseconds
            self.arrivals.append((t, info["source_timestamp"], info["received_timestamp"]))

    def _on_status(self, msg) -> None:
        d = json.loads(msg.data)
        with self.lock:
            self.diags.append(d)

    def last(self) -> dict:
        """The controller's latest status (empty before the first)."""
        with self.lock:
            return dict(self.diags[-1]) if self.diags else {}

    def send_goal(self, pose) -> None:
        from ..core.transforms import matrix_to_quat_xyzw

        m = self._PoseStamped()
        m.header.frame_id = "wam_base"
        m.pose.position.x, m.pose.position.y, m.pose.position.z = (float(v) for v in pose.translation)
        o = m.pose.orientation
        o.x, o.y, o.z, o.w = matrix_to_quat_xyzw(pose.rotation)
        self.goal_pub.publish(m)

    def send_obstacles(self) -> None:
        m = self._PoseArray()
        m.header.frame_id = "wam_base"
        m.poses = obstacle_poses(self.sc.obstacles)
        self.obs_pub.publish(m)

    def close(self) -> None:
        import rclpy

        self.ex.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)
        self.spin.join(timeout=2.0)


def _raise_own_priorities(loop_priority: int) -> None:
    """The DDS threads (they take the reception timestamps) above the controller's loop, like a driver's: an
    instrument that waited for the controller's CPU time would measure its own scheduling; the Python threads
    (callbacks, goals) below it, so that collecting the figures does not delay the controller."""
    try:
        tids = os.listdir("/proc/self/task")
    except OSError:
        return
    for tid in tids:
        try:
            dds = Path(f"/proc/self/task/{tid}/comm").read_text().startswith("dds.")
        except OSError:
            continue    # the thread is gone
        prio = loop_priority + BENCH_DDS_PRIORITY_ABOVE if dds else loop_priority - 20
        if set_fifo(min(99, max(1, prio)), int(tid)) is not None:
            return      # not permitted: no thread will be


def _measure(probe: _Probe, procs: list, sc, duration: float, log_dir: Path) -> dict:
    """Wait for the controller to be idle, start the task (if any), and record for ``duration`` s, sending the
    next goal whenever one ends. The window's diagnostics, its commands (callback s, published ns, received ns),
    its monotonic and wall-clock bounds, the load averages and the goals sent."""
    lock, arrivals, diags, last = probe.lock, probe.arrivals, probe.diags, probe.last
    end = time.monotonic() + 120.0
    while time.monotonic() < end and not (last().get("state") == "idle" and arrivals):
        if any(p.poll() is not None for p in procs):
            raise RuntimeError(f"a process exited at start-up; see {log_dir}")
        time.sleep(0.1)
    if last().get("state") != "idle":
        raise RuntimeError(f"controller not idle after 120 s; see {log_dir}")
    targets = [sc.goal, sc.start] if sc else []
    moving = sc is not None and sc.world() is not None  # obstacle_player publishes them
    if moving:  # the goal waits for the player's first poses (the shapes have none)
        end = time.monotonic() + 60.0
        while time.monotonic() < end and not diag_float(last(), "obstacle_version", 0) > 0:
            time.sleep(0.1)
    if sc:
        if not moving:
            probe.send_obstacles()
        time.sleep(0.5)
        probe.send_goal(targets[0])
    time.sleep(1.0)  # let the task start
    with lock:
        i0, d0 = len(arrivals), len(diags)
    load0 = os.getloadavg()
    t0, w0 = time.monotonic(), time.time()
    goals = 1
    while time.monotonic() - t0 < duration:
        time.sleep(0.2)
        if sc:
            if not moving:
                probe.send_obstacles()  # a tracker repeats the same poses: the plan must not be disturbed
            if last().get("state") in ("done", "no_solution"):
                probe.send_goal(targets[goals % 2])
                goals += 1
    t1, w1 = time.monotonic(), time.time()
    load1 = os.getloadavg()
    with lock:
        window = diags[d0:]
    time.sleep(1.0)  # commands received in the window but not yet through this process's callbacks
    with lock:
        arr = np.array(arrivals[i0:], dtype=float).reshape(-1, 3)
    # the window by reception time (a callback running behind must not lower the rate)
    arr = arr[(arr[:, 2] >= w0 * 1e9) & (arr[:, 2] < w1 * 1e9)]
    return {"window": window, "arr": arr, "t": (t0, t1), "w": (w0, w1), "load": (load0, load1), "goals": goals}


def bench_rate(rate: float, duration: float, scenario: str | None, loop_priority: int, domain: int,
               log_dir: Path, decision_worker: str = "process", extra: dict | None = None,
               decision_parallel: bool = False) -> dict:
    """Start the controller and ideal_arm at ``rate``, measure for ``duration`` s, stop them: the figures.

    Raises:
        RuntimeError: a process exited at start-up, or the controller was not idle within 120 s.
    """
    import yaml

    from ..core.scenario import load_scenario

    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONUNBUFFERED="1")
    if decision_parallel:  # the controller's decision worker rolls behaviour (2) out in a helper process
        env["CTS_DECISION_PARALLEL"] = "1"
    sc = load_scenario(scenario) if scenario else None
    # ~/status at 50 Hz (unless -p says otherwise): the per-decision latencies are read from its samples
    params = controller_params(rate, sc, loop_priority, decision_worker, {"status_rate_hz": 50.0, **(extra or {})})
    pfile = log_dir / f"controller_{int(rate)}.yaml"
    pfile.write_text(yaml.safe_dump({"/**": {"ros__parameters": params}}))
    arm_prio = max(1, loop_priority - ARM_PRIORITY_BELOW) if loop_priority > 0 else 0
    arm_args = ["-p", f"rate_hz:={float(rate)}", "-p", f"priority:={arm_prio}"] + (
        ["-p", f"start_scenario:={scenario}"] if sc else [])
    moving = sc is not None and sc.world() is not None
    names_ = ("controller", "ideal_arm") + (("obstacle_player",) if moving else ())
    logs = [open(log_dir / f"{n}_{int(rate)}.log", "w") for n in names_]
    procs = [subprocess.Popen(node_command("controller") + ["--ros-args", "--params-file", str(pfile)],
                              env=env, stdout=logs[0], stderr=subprocess.STDOUT),
             subprocess.Popen(node_command("ideal_arm") + ["--ros-args", *arm_args], env=env,
                              stdout=logs[1], stderr=subprocess.STDOUT)]
    if moving:
        # a scenario whose obstacles move: their poses at 30 Hz from a process of their own, the scenario's time
        # each task's (issue 12), so each goal meets the pole's motion again
        procs.append(subprocess.Popen(node_command("obstacle_player") + ["--ros-args", "-p",
                                                                         f"scenario:={scenario}"],
                                      env=env, stdout=logs[2], stderr=subprocess.STDOUT))
    probe = _Probe(domain, sc)
    if loop_priority > 0:
        _raise_own_priorities(loop_priority)
    try:
        run = _measure(probe, procs, sc, duration, log_dir)
    finally:
        for p in procs:
            p.send_signal(signal.SIGINT)
        for p in procs:
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                p.kill()
        probe.close()
        for f in logs:
            f.close()
    arr = run["arr"]
    np.save(log_dir / f"commands_{int(rate)}.npy", arr)  # (callback monotonic s, published ns, received ns)
    res = _figures(rate, scenario, decision_worker, loop_priority, extra, sc, run)
    res["decision_parallel"] = bool(decision_parallel)
    return res


def _figures(rate: float, scenario: str | None, decision_worker: str, loop_priority: int, extra: dict | None, sc,
             run: dict) -> dict:
    """One rate's result (the --json object's entry) from a measured window."""
    window, arr = run["window"], run["arr"]
    (t0, t1), (w0, w1), (load0, load1) = run["t"], run["w"], run["load"]
    period = 1.0 / rate
    at = {"callback": arr[:, 0], "published": arr[:, 1] * 1e-9, "received": arr[:, 2] * 1e-9}

    first, lastd = (window[0], window[-1]) if window else ({}, {})
    lat_mean = [diag_float(d, "state_to_command_mean_ms") for d in window]
    lat_max = [diag_float(d, "state_to_command_max_ms") for d in window]
    loop_max = [diag_float(d, "loop_period_max_ms") for d in window]
    return {
        "rate_hz": rate,
        "duration_s": round(t1 - t0, 2),
        "task": scenario or "none (holding)",
        "decision_worker": decision_worker,
        "loop_priority": loop_priority,
        "controller_params": dict(extra or {}),
        "goals_sent": run["goals"] if sc else 0,
        "load_average_before": [round(x, 2) for x in load0],
        "load_average_after": [round(x, 2) for x in load1],
        "achieved_rate_hz": len(arr) / (w1 - w0),
        **period_stats(at["received"], period, ""),
        **period_stats(at["published"], period, "published_"),
        **period_stats(at["callback"], period, "callback_"),
        "loop_period_max_ms": float(np.nanmax(loop_max)) if loop_max else math.nan,
        "overruns": int(diag_float(lastd, "overruns") - diag_float(first, "overruns")) if window else -1,
        "skipped_ticks": int(diag_float(lastd, "skipped_ticks") - diag_float(first, "skipped_ticks")) if window else -1,
        "state_to_command_mean_ms": float(np.nanmean(lat_mean)) if lat_mean else math.nan,
        "state_to_command_max_ms": float(np.nanmax(lat_max)) if lat_max else math.nan,
        "decision_latency_max_ticks": int(diag_float(lastd, "decision_latency_max_ticks")) if window else -1,
        "decision_wait_ticks": int(diag_float(lastd, "decision_wait_ticks")) if window else -1,
        "decisions": int(diag_float(lastd, "decisions")) if window else -1,
        "obstacle_to_decision_max_ticks": int(diag_float(lastd, "obstacle_to_decision_max_ticks", -1))
        if window else -1,
        "self_motion_periods": int(diag_float(lastd, "self_motion_periods")) if window else -1,
        "final_state": lastd.get("state", "?"),
        **decision_stats(window, rate),
    }


def decision_stats(window: list[dict], rate: float) -> dict:
    """Per-decision latencies (ms: p50, p99, max and the count) from the ``~/status`` samples of the window: a
    sample whose ``decisions`` count rose carries the latest decision's ``decision_latency_ticks`` and, if it was
    against obstacles that voided the plan, ``obstacle_to_decision_ticks`` (a new value). Sampled at
    status_rate_hz: decisions closer together than a status period are seen as one (the max stays exact in
    ``*_max_ticks``)."""
    comp, o2d = [], []
    prev_n, prev_o = 0.0, -1.0
    for d in window:
        n, o = diag_float(d, "decisions", 0), diag_float(d, "obstacle_to_decision_ticks", -1)
        if n > prev_n:
            lat = diag_float(d, "decision_latency_ticks", -1)
            if lat >= 0:
                comp.append(lat)
            if o >= 0 and o != prev_o:
                o2d.append(o)
        prev_n, prev_o = n, o
    out = {}
    for key, ticks in (("decision_latency", comp), ("obstacle_to_decision", o2d)):
        ms = np.array(ticks, dtype=float) * 1e3 / rate
        out[f"{key}_samples"] = int(len(ms))
        for name, q in (("p50", 50), ("p99", 99), ("max", 100)):
            out[f"{key}_{name}_ms"] = float(np.percentile(ms, q)) if len(ms) else math.nan
    return out


def period_stats(t: np.ndarray, period: float, prefix: str) -> dict:
    """Periods between consecutive times ``t`` (s): p50/p99/max, p99 of |period - nominal|, and how many
    exceeded 1.5 nominal periods (a tick that came late by more than half a period)."""
    dt = np.diff(t) if len(t) > 1 else np.array([math.nan])
    return {f"{prefix}period_p50_ms": float(np.percentile(dt, 50) * 1e3),
            f"{prefix}period_p99_ms": float(np.percentile(dt, 99) * 1e3),
            f"{prefix}period_max_ms": float(np.max(dt) * 1e3),
            f"{prefix}period_error_p99_ms": float(np.percentile(np.abs(dt - period), 99) * 1e3),
            f"{prefix}late_periods": int(np.sum(dt > 1.5 * period))}


def _spin(ex, ctx) -> None:
    while ctx.ok():
        try:
            ex.spin_once(timeout_sec=0.05)
        except Exception:  # noqa: BLE001 - shutting down
            return


def main(argv: list[str] | None = None) -> int:
    """``node_bench``: exit status 0, or 1 when a rate could not be measured."""
    ap = argparse.ArgumentParser(prog="node_bench", description=__doc__.split("\n\n")[0])
    ap.add_argument("--rates", type=float, nargs="+", default=[500.0, 1000.0])
    ap.add_argument("--duration", type=float, default=30.0, help="seconds measured per rate")
    ap.add_argument("--scenario", default="wam_one_pole", help="the task that keeps the controller busy")
    ap.add_argument("--no-task", action="store_true", help="measure the controller holding, with no task")
    ap.add_argument("--loop-priority", type=int, default=50, help="controller loop_priority (0: no SCHED_FIFO)")
    ap.add_argument("--decision-worker", choices=("process", "thread"), default="process")
    ap.add_argument("--decision-parallel", action="store_true",
                    help="behaviour (2) of each decision in a helper process (CTS_DECISION_PARALLEL=1)")
    ap.add_argument("-p", "--param", action="append", default=[], metavar="NAME:=VALUE",
                    help="a further controller parameter (VALUE in YAML), e.g. -p publish_at_deadline:=false")
    ap.add_argument("--json", action="store_true", help="print the figures as JSON")
    ap.add_argument("--logs", type=Path, default=None, help="keep the processes' logs here")
    args = ap.parse_args(argv)
    import yaml

    extra = {}
    for item in args.param:
        name, sep, value = item.partition(":=")
        if not sep or not name:
            ap.error(f"--param {item!r}: expected NAME:=VALUE")
        extra[name] = yaml.safe_load(value)
    log_dir = args.logs or Path(tempfile.mkdtemp(prefix="node_bench_"))
    log_dir.mkdir(parents=True, exist_ok=True)
    domain = 1 + (os.getpid() * 13) % 100
    results = []
    for i, rate in enumerate(args.rates):
        try:
            results.append(bench_rate(rate, args.duration, None if args.no_task else args.scenario,
                                      args.loop_priority, (domain + i) % 100 + 1, log_dir,
                                      args.decision_worker, extra, args.decision_parallel))
        except RuntimeError as exc:
            print(f"node_bench: {rate:g} Hz: {exc}", file=sys.stderr)
            return 1
    if args.json:
        print(json.dumps(results, indent=2))
        return 0
    for r in results:
        print(f"--- {r['rate_hz']:g} Hz, {r['duration_s']:g} s, task: {r['task']}, decision worker: "
              f"{r['decision_worker']}, loop_priority {r['loop_priority']}"
              + "".join(f", {k} {v}" for k, v in r["controller_params"].items()) + " ---")
        print(f"load average           {r['load_average_before']} before, {r['load_average_after']} after")
        print(f"achieved rate          {r['achieved_rate_hz']:.1f} Hz")
        for where, pre in (("received", ""), ("published", "published_"), ("callback", "callback_")):
            print(f"tick period, {where:9s} p50 {r[pre + 'period_p50_ms']:.3f}  p99 {r[pre + 'period_p99_ms']:.3f}  "
                  f"max {r[pre + 'period_max_ms']:.3f} ms, p99 error {r[pre + 'period_error_p99_ms']:.3f} ms, "
                  f"{r[pre + 'late_periods']} > 1.5 periods")
        print(f"loop's own period max  {r['loop_period_max_ms']:.3f} ms")
        print(f"overruns               {r['overruns']} (ticks later than one period), {r['skipped_ticks']} slots "
              "skipped by resyncs")
        print(f"joint_state->command   mean {r['state_to_command_mean_ms']:.3f}  max "
              f"{r['state_to_command_max_ms']:.3f} ms")
        print(f"decisions              latency max {r['decision_latency_max_ticks']} ticks, loop held "
              f"{r['decision_wait_ticks']} ticks waiting, {r['self_motion_periods']} self-motion periods, "
              f"{r['goals_sent']} goals, final state {r['final_state']}")
        print(f"obstacle -> decision   max {r['obstacle_to_decision_max_ticks']} ticks over {r['decisions']} "
              "decisions (from the obstacles that voided the plan to the decision against them)")
        print(f"per decision (sampled) computation p50 {r['decision_latency_p50_ms']:.0f}  p99 "
              f"{r['decision_latency_p99_ms']:.0f}  max {r['decision_latency_max_ms']:.0f} ms "
              f"({r['decision_latency_samples']}); obstacle -> decision p50 {r['obstacle_to_decision_p50_ms']:.0f}  "
              f"p99 {r['obstacle_to_decision_p99_ms']:.0f}  max {r['obstacle_to_decision_max_ms']:.0f} ms "
              f"({r['obstacle_to_decision_samples']})")
    print(f"logs: {log_dir}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
