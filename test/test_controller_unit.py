"""Unit tests of the controller's pure logic (cts_ros.control): parameters, message validation, the command
safety filter, and the per-tick state machine with its decision worker, driven with a simulated clock (no
DDS here; the topic-level tests are in test_controller_node.py)."""
from __future__ import annotations

import math
import time

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as hs

from cts_ros.control import (LIMIT_SLACK, ConfigError, ControlCore, ControllerConfig, InputError, TaskSpec,
                             host_speed_check, measure_step_cost, parse_goal, parse_joint_state, parse_obstacles,
                             safe_command, steps_for)
from cts_ros.core.model import load_robot
from cts_ros.core.scenario import load_scenario
from cts_ros.core.strategy import run
from cts_ros.core.trajectory import error_norms

WAM = [f"wam_j{i}" for i in range(1, 8)]
_wam = load_robot("wam7")
LOWER, UPPER = _wam.lower, _wam.upper


@pytest.fixture(scope="module")
def wam():
    return load_robot("wam7")


# --- parameters ----------------------------------------------------------------------------------------
def test_defaults_are_valid(wam):
    cfg, robot = ControllerConfig.from_params({}, wam)
    assert cfg.joint_names == WAM and cfg.rate_hz == 500.0 and cfg.base_frame == "wam_base"
    assert cfg.params.dt == pytest.approx(1 / 500) and cfg.max_step == pytest.approx(1.0 / 500)


@pytest.mark.parametrize("values, word", [
    ({"rate_hz": -5.0}, "rate_hz"),
    ({"rate_hz": "fast"}, "rate_hz"),
    ({"method": "magic"}, "method"),
    ({"k": -0.1}, "k"),
    ({"delta": 1.5}, "delta"),
    ({"lookahead_steps": 1.5}, "lookahead_steps"),
    ({"max_joint_velocity": 0.0}, "max_joint_velocity"),
    ({"state_timeout": float("nan")}, "state_timeout"),
    ({"joint_names": ["a", "b"]}, "joint_names"),
    ({"obstacle_shapes": ["{shape: blob}"]}, "obstacle_shapes[0]"),
    ({"obstacle_shapes": ["{shape: sphere, radius: -1}"]}, "obstacle_shapes[0]"),
    ({"obstacle_shapes": ["[unclosed"]}, "obstacle_shapes[0]"),
    ({"diagnostics_rate_hz": 1.0}, "diagnostics_rate_hz"),
    ({"typo_param": 1}, "typo_param"),
    ({"loop_wake_ahead": 0.002}, "loop_wake_ahead"),  # a whole period at 500 Hz
    ({"loop_wake_ahead": -1e-4}, "loop_wake_ahead"),
    ({"switch_interval": 0.0}, "switch_interval"),
    ({"publish_at_deadline": "yes"}, "publish_at_deadline"),
    ({"worker_cpus": [-1]}, "worker_cpus"),
    ({"worker_cpus": "0"}, "worker_cpus"),
    ({"weight_joint": -1}, "weight_joint"),  # a joint index: 0 <= weight_joint < n
    ({"weight_joint": 7}, "weight_joint"),
    ({"max_joint_velocity": [0.5] * 6}, "max_joint_velocity"),  # one per joint: 7 for the WAM
    ({"max_joint_velocity": [0.5, 0.5, 0.0, 0.6, 1.0, 1.0, 1.0]}, "max_joint_velocity[2]"),
    ({"max_joint_velocity": "fast"}, "max_joint_velocity"),
    ({"max_tracking_error": 0.0}, "max_tracking_error"),
    ({"max_tracking_error": 0.001}, "max_tracking_error"),  # below one step (1 rad/s at 500 Hz: 0.002 rad)
])
def test_bad_parameter_gives_one_line_reason(wam, values, word):
    with pytest.raises(ConfigError) as exc:
        ControllerConfig.from_params(values, wam)
    msg = str(exc.value)
    assert word in msg and "\n" not in msg


def test_max_joint_velocity_per_joint_or_one_for_all(wam):
    cfg, _ = ControllerConfig.from_params({"max_joint_velocity": [0.5, 0.5, 0.6, 0.6, 1.0, 1.0, 1.0]}, wam)
    assert np.allclose(cfg.max_step, np.array([0.5, 0.5, 0.6, 0.6, 1.0, 1.0, 1.0]) / 500)
    cfg, _ = ControllerConfig.from_params({"max_joint_velocity": 0.8}, wam)
    assert np.allclose(cfg.max_step, np.full(7, 0.8 / 500))


def test_shipped_config_is_valid_and_within_the_driver_limits(wam):
    """config/controller.yaml as shipped: valid, and no joint faster than wam.yaml's driver velocity_limits (the
    driver limits its reference per joint: a faster command would leave the swept-checked path)."""
    import yaml
    from pathlib import Path

    root = Path(__file__).resolve().parents[1] / "config"
    ctl = yaml.safe_load((root / "controller.yaml").read_text())["/**"]["ros__parameters"]
    drv = yaml.safe_load((root / "wam.yaml").read_text())["/**"]["ros__parameters"]
    cfg, _ = ControllerConfig.from_params(ctl, wam)
    assert np.all(cfg.max_joint_velocity <= np.array(drv["velocity_limits"]))
    assert cfg.max_tracking_error < drv["max_joint_step"]


def test_bad_robot_is_a_config_error():
    with pytest.raises(ConfigError, match="robot"):
        ControllerConfig.from_params({"robot": "no_such_robot"})


def test_integer_for_a_float_knob_is_accepted(wam):
    cfg, _ = ControllerConfig.from_params({"rate_hz": 250, "k": 1}, wam)
    assert cfg.rate_hz == 250.0 and cfg.params.k == 1.0


def test_shapes_with_and_without_initial_poses(wam):
    cfg, _ = ControllerConfig.from_params({"obstacle_shapes": ["{shape: sphere, radius: 0.1}"]}, wam)
    assert cfg.initial_obstacles() is None  # poses unknown until a message
    cfg, _ = ControllerConfig.from_params(
        {"obstacle_shapes": ["{shape: cylinder, radius: 0.01, length: 0.7, bottom: [0.35, 0, 0]}"]}, wam)
    (obs,) = cfg.initial_obstacles()
    assert np.allclose(obs.position, [0.35, 0.0, 0.35])


# --- message validation --------------------------------------------------------------------------------
def test_joint_state_matched_by_name_extra_ignored():
    names = ["gripper"] + WAM[::-1]
    pos = [9.0] + list(range(7))[::-1]
    assert np.allclose(parse_joint_state(names, pos, WAM), np.arange(7))


@pytest.mark.parametrize("names, pos", [
    (WAM, [0.0] * 6),  # wrong length
    (WAM[:6] + ["other"], [0.0] * 7),  # unknown name, ours missing
    (WAM, [0.0] * 6 + [math.nan]),
    (WAM, [0.0] * 6 + [math.inf]),
    ([], []),
])
def test_bad_joint_states_rejected(names, pos):
    with pytest.raises(InputError):
        parse_joint_state(names, pos, WAM)


def test_obstacles_validation():
    ok = [((0.3, 0.0, 0.35), (0.0, 0.0, 0.0, 1.0))]
    pos, rot = parse_obstacles(ok, 1)
    assert np.allclose(pos[0], [0.3, 0, 0.35]) and np.allclose(rot[0], np.eye(3))
    with pytest.raises(InputError, match="2 poses but 1"):
        parse_obstacles(ok * 2, 1)
    with pytest.raises(InputError):
        parse_obstacles([((math.nan, 0, 0), (0, 0, 0, 1))], 1)
    with pytest.raises(InputError):
        parse_obstacles([((0, 0, 0), (0, 0, 0, 0))], 1)  # zero quaternion


def test_goal_validation():
    g = parse_goal("wam_base", "wam_base", (0.5, -0.5, 0.5), (1.0, 0.0, 0.0, 0.0))
    assert np.allclose(g.rotation, np.diag([1.0, -1.0, -1.0]))
    with pytest.raises(InputError, match="frame"):
        parse_goal("world", "wam_base", (0.5, 0, 0.5), (0, 0, 0, 1))
    with pytest.raises(InputError, match="frame"):
        parse_goal("", "wam_base", (0.5, 0, 0.5), (0, 0, 0, 1))
    with pytest.raises(InputError, match="finite"):
        parse_goal("wam_base", "wam_base", (math.nan, 0, 0.5), (0, 0, 0, 1))


def test_steps_from_speeds(wam):
    cfg, _ = ControllerConfig.from_params({"task_speed": 0.05, "task_angular_speed": 0.5}, wam)
    R = pin.rpy.rpyToMatrix(np.array([math.pi, 0.0, 0.0]))
    a, b = pin.SE3(R, np.array([0.5, 0.1, 0.5])), pin.SE3(R, np.array([0.5, -0.5, 0.5]))
    assert steps_for(wam, a, b, cfg) == 6000  # the paper's WAM task: 0.6 m at 0.05 m/s, 500 Hz
    turn = pin.SE3(R @ pin.exp3(np.array([0.0, 0.0, 1.0])), a.translation)
    assert steps_for(wam, a, turn, cfg) == 1000  # 1 rad at 0.5 rad/s


# --- the command safety filter -------------------------------------------------------------------------
finite_or_not = hs.one_of(hs.floats(-10, 10), hs.just(math.nan), hs.just(math.inf), hs.just(-math.inf),
                          hs.floats(-1e300, 1e300))


@settings(max_examples=300, deadline=None)
@given(q_prev=hs.lists(hs.floats(0.0, 1.0), min_size=7, max_size=7),
       q_des=hs.lists(finite_or_not, min_size=7, max_size=7),
       max_step=hs.floats(1e-6, 0.1))
def test_safe_command_invariants(q_prev, q_des, max_step):
    lo, hi = LOWER, UPPER
    prev = np.clip(lo + np.asarray(q_prev) * (hi - lo), lo, hi)
    q, _ = safe_command(prev, np.asarray(q_des), lo, hi, max_step)
    assert np.all(np.isfinite(q))
    assert np.all(q >= lo) and np.all(q <= hi)
    assert np.max(np.abs(q - prev)) <= max_step + 1e-12  # + rounding of q_prev + step


@settings(max_examples=300, deadline=None)
@given(q_prev=hs.lists(hs.floats(-LIMIT_SLACK, LIMIT_SLACK), min_size=7, max_size=7),
       q_des=hs.lists(finite_or_not, min_size=7, max_size=7),
       max_step=hs.floats(1e-6, 0.1))
def test_safe_command_from_outside_the_limits_goes_no_farther_out(q_prev, q_des, max_step):
    """q_prev past the limits (the first command, the measured position, up to LIMIT_SLACK out): a joint outside
    goes no farther out than q_prev, a joint inside stays inside, and the step stays within max_step."""
    lo, hi = LOWER, UPPER
    off = np.asarray(q_prev)
    prev = np.where(off > 0, hi + off, np.where(off < 0, lo + off, 0.5 * (lo + hi)))
    q, _ = safe_command(prev, np.asarray(q_des), lo, hi, max_step)

    def outside(x):
        return np.maximum(lo - x, 0.0) + np.maximum(x - hi, 0.0)

    assert np.all(np.isfinite(q))
    assert np.all(outside(q) <= outside(prev))
    inside = outside(prev) == 0
    assert np.all(outside(q)[inside] == 0)
    assert np.max(np.abs(q - prev)) <= max_step + 1e-12


def test_safe_command_wrong_size_holds(wam):
    prev = np.zeros(7)
    q, modified = safe_command(prev, np.ones(3), wam.lower, wam.upper, 0.01)
    assert modified and np.array_equal(q, prev)


# --- the state machine, simulated clock ----------------------------------------------------------------
def make_core(scenario: str, **overrides):
    sc = load_scenario(scenario)
    knobs = {k: v for k, v in sc.params.__dict__.items() if k != "dt"}
    rate = 1.0 / sc.params.dt
    shapes = [{**o.shape_dict(), "position": o.position.tolist()} for o in sc.obstacles]
    vmax = float(np.min(sc.robot.velocity_limit))
    values = {"robot": sc.robot.name, "rate_hz": rate, "obstacle_shapes": shapes, "max_joint_velocity": vmax,
              # the default where valid; the planar arm's 10 rad/s at 100 Hz makes 0.1 rad a step per tick
              "max_tracking_error": max(0.1, 3 * vmax / rate), **knobs, **overrides}
    cfg, robot = ControllerConfig.from_params(values)
    core = ControlCore(cfg, robot, lambda: load_robot(sc.robot.name))
    return sc, core


class Sim:
    """An ideal arm on a simulated clock: the measured state is the last command."""

    def __init__(self, core: ControlCore, q0: np.ndarray) -> None:
        self.core, self.q, self.now, self.cmds = core, q0.copy(), 100.0, []

    def tick(self, n: int = 1, fresh: bool = True) -> np.ndarray | None:
        out = None
        for _ in range(n):
            self.now += self.core.cfg.dt
            if fresh:
                self.core.on_joint_state(self.q.copy(), self.now, self.now)
            out = self.core.tick(self.now, self.now)
            if out is not None:
                self.q = out.copy()
                self.cmds.append(out.copy())
        return out

    def run_until(self, modes: tuple[str, ...], max_ticks: int, real_seconds: float = 300.0) -> None:
        t_end = time.monotonic() + real_seconds
        for _ in range(max_ticks):
            self.tick()
            if self.core.mode in modes or time.monotonic() > t_end:
                return


def test_no_command_before_state_then_first_command_is_measured():
    sc, core = make_core("planar_point")
    sim = Sim(core, sc.q0)
    try:
        assert core.tick(1.0) is None and core.status.state == "waiting_for_state"
        q_meas = sc.q0 + 0.01
        core.on_joint_state(q_meas, 1.0, 1.0)
        cmd = core.tick(1.001)
        assert np.array_equal(cmd, q_meas)
        # stale states: fault, holding; fresh again: the fault clears
        held = core.tick(5.0)
        assert core.status.state == "fault" and np.array_equal(held, q_meas)
        core.on_joint_state(q_meas, 5.0, 5.0)
        core.tick(5.001)
        assert core.status.state == "idle"
    finally:
        core.worker.stop()
        del sim


def test_a_state_re_sent_with_the_same_stamp_is_not_fresh():
    # a stuck publisher re-sending its last state (same header stamp) must not keep the controller going
    sc, core = make_core("planar_point")
    try:
        core.on_joint_state(sc.q0, 1.0, 1.0)
        core.tick(1.001)
        assert core.status.state == "idle"
        for k in range(1, 30):  # arrives every tick, always stamped 1.0
            core.on_joint_state(sc.q0, 1.0 + 0.01 * k, 1.0)
            core.tick(1.001 + 0.01 * k)
        assert core.status.state == "fault"
        core.on_joint_state(sc.q0, 1.3, 1.3)  # a new measurement: fresh again
        core.tick(1.301)
        assert core.status.state == "idle"
    finally:
        core.worker.stop()


@pytest.mark.parametrize("scenario, worker, lead", [("planar_point", "process", 500), ("planar_point", "thread", 0),
                                                     ("planar_point", "process", 0),
                                                     ("wam_two_poles", "process", 10**6)])
def test_online_loop_reproduces_offline_algorithm_1(scenario, worker, lead):
    """The loop with its worker executes exactly the offline Algorithm 1 run (core.strategy.run), step for
    step, while never waiting inside a tick: until a decision is ready it holds and publishes the hold.
    Both worker kinds (a child process, the default, and a thread), with and without plan-ahead at the start.
    Two poles planned whole before moving: the worker's predicted path is the loop's, bit for bit, through five
    self-motion periods (distances a function of q alone, the period executed exactly as rolled out), so no
    decision is ever waited for."""
    sc, core = make_core(scenario, decision_worker=worker, start_lead_steps=lead)
    offline = run(sc.planner(), sc.q0)
    sim = Sim(core, sc.q0)
    try:
        sim.tick()
        core.on_goal(TaskSpec(sc.goal, sc.steps, sc.start, sc.angle_path))
        for _ in range(400000):
            sim.tick()
            if core.mode in ("done", "no_solution"):
                break
        cmds = np.array(sim.cmds)
        moved = np.concatenate([[True], np.any(np.diff(cmds, axis=0) != 0, axis=1)])
        executed = cmds[moved]  # drop the holds while waiting for decisions
        n = len(offline.q)
        assert len(executed) >= n - 1
        assert np.max(np.abs(executed[:n] - offline.q[:len(executed[:n])])) < 1e-9
        assert core.status.self_motion_periods == len(offline.self_motion)
        expected = "done" if offline.task_completed else "no_solution"
        assert core.mode == expected
        # each period's decision came from the worker, its latency measured in ticks (-1 until one is)
        assert core.status.decisions == core.status.self_motion_periods
        assert core.status.decision_latency_ticks >= 0
        s = core.status
        if lead >= sc.steps:
            # the whole task was planned before the arm moved: every decision was ready at its step
            assert s.start_wait_ticks > 0 and s.decision_wait_ticks == 0 and s.decision_lead_ticks >= 0
        else:
            # no plan-ahead: the arm moved at once; a decision not ready at its step was waited for by holding
            assert s.start_wait_ticks == 0
        # every tick published a command; each one that did not move is a tick spent waiting (at the start or for
        # a decision) or the final one, reporting done
        holds = int(np.sum(~moved))
        assert holds - (s.start_wait_ticks + s.decision_wait_ticks) in (0, 1), (holds, s)
    finally:
        core.worker.stop()


def test_obstacle_moved_onto_the_path_stops_without_collision():
    sc, core = make_core("planar_point", method="gradient_projection")
    sim = Sim(core, sc.q0)
    try:
        sim.tick()
        core.on_goal(TaskSpec(sc.goal, sc.steps, sc.start, sc.angle_path))
        sim.tick(50)
        # put the point obstacle right on the arm's current link 2
        st = core.field.evaluate(core.q_cmd, "none")
        on_link = core.robot.model  # noqa: F841 - readability
        target = st.p_link[1] + np.array([0.0, 0.0, 0.0])
        core.on_obstacles(target.reshape(1, 3), np.eye(3).reshape(1, 3, 3))
        sim.tick(20)
        assert core.mode == "no_solution"
        held = sim.cmds[-1]
        sim.tick(10)
        assert np.array_equal(sim.cmds[-1], held)
    finally:
        core.worker.stop()


@pytest.mark.parametrize("stop_clearance", [0.0, 0.005])
def test_commands_keep_stop_clearance_from_obstacles(stop_clearance):
    # gradient projection drives the WAM into the pole (offline it collides at step ~3619): the loop holds before
    # the step that would collide, and with stop_clearance it holds that much earlier, leaving a real arm room
    # to overshoot the stopping command
    sc, core = make_core("wam_one_pole", method="gradient_projection", stop_clearance=stop_clearance)
    sim = Sim(core, sc.q0)
    try:
        sim.tick()
        core.on_goal(TaskSpec(sc.goal, sc.steps, sc.start, sc.angle_path))
        sim.run_until(("done", "no_solution"), 20000)
        assert core.mode == "no_solution"
        h = [core.field.hstar(q) for q in sim.cmds[-300:]]
        assert min(h) > stop_clearance  # every command sent keeps the clearance
        if stop_clearance > 0:
            assert "stop_clearance" in core.status.reason
        else:
            assert min(h) < 0.005  # without it the arm is commanded right up to the pole
    finally:
        core.worker.stop()


def test_obstacle_change_during_self_motion_is_rechecked():
    sc, core = make_core("planar_point")
    sim = Sim(core, sc.q0)
    try:
        sim.tick()
        core.on_goal(TaskSpec(sc.goal, sc.steps, sc.start, sc.angle_path))
        sim.run_until(("self_motion", "done", "no_solution"), 100000)
        assert core.mode == "self_motion"
        v0 = core.version
        o = core.field.obstacles[0]
        core.on_obstacles((o.position + [0.0, 0.0, 1e-3]).reshape(1, 3), o.rotation.reshape(1, 3, 3))
        sim.tick()
        assert core.version == v0 + 1
        for _ in range(100000):
            sim.tick()
            if core.status.rechecks or core.mode in ("done", "no_solution"):
                break
        assert core.status.rechecks >= 1  # the period was rolled out again against the new set
        assert core.period is None or core.period.version == core.version
        # noise below obstacle_tolerance keeps the set (and the plan)
        v1 = core.version
        o = core.field.obstacles[0]
        core.on_obstacles((o.position + 1e-6).reshape(1, 3), o.rotation.reshape(1, 3, 3))
        sim.tick()
        assert core.version == v1
    finally:
        core.worker.stop()


@pytest.mark.parametrize("worker", ["process", "thread"])
def test_loop_off_the_predicted_path_asks_for_its_own_decision(worker):
    """If the loop's state is not the one the worker predicted (here: nudged by 1e-6 rad after the start), the
    anticipated decision does not apply; the loop asks for one at exactly its own (t, q), and is not stuck."""
    sc, core = make_core("planar_point", decision_worker=worker, start_lead_steps=0)
    sim = Sim(core, sc.q0)
    try:
        sim.tick()
        core.on_goal(TaskSpec(sc.goal, sc.steps, sc.start, sc.angle_path))
        sim.tick(3)
        core.q_cmd = core.q_cmd + 1e-6  # off the worker's predicted path (the next step absorbs it)
        sim.run_until(("done", "no_solution"), 400000)
        assert core.mode in ("done", "no_solution")
        assert core.status.decisions >= 1 and core.status.self_motion_periods >= 1
    finally:
        core.worker.stop()


# --- start_task from away: the approach phase ----------------------------------------------------------
WAM_HOME = np.array([0.0, -2.0, 0.0, 3.13, 0.0, 0.0, 0.0])  # where the (simulated) WAM starts; J4 past 3.1


def into_limits_ticks(core: ControlCore, q: np.ndarray) -> int:
    """Ticks after the first command (the measured q) that bring a q outside the joint limits inside, at each
    joint's max_step: ceil(excess / max_step) of the slowest joint (0 if q is inside)."""
    excess = np.abs(np.clip(q, core.lower, core.upper) - q)
    return int(np.max(np.ceil(excess / core.max_step)))


def make_start_core(scenario: str, obstacles: list[dict] | None = None, **overrides):
    from cts_ros.control import scenario_start

    sc = load_scenario(scenario)
    shapes = obstacles if obstacles is not None else [
        {**o.shape_dict(), "position": o.position.tolist()} for o in sc.obstacles]
    values = {"robot": sc.robot.name, "rate_hz": 500.0, "obstacle_shapes": shapes, "approach_velocity": 0.3,
              "decision_worker": "thread", **overrides}
    cfg, robot = ControllerConfig.from_params(values)
    core = ControlCore(cfg, robot, lambda: load_robot(sc.robot.name),
                       lambda q: scenario_start(robot, sc, q))
    return sc, core


def test_start_task_away_from_start_approaches_on_a_joint_line_then_runs_the_scenario_task():
    sc, core = make_start_core("wam_one_pole")
    sim = Sim(core, WAM_HOME)
    try:
        first = sim.tick()
        assert first is not None and np.array_equal(first, WAM_HOME)  # home is the first command, as measured
        k = into_limits_ticks(core, WAM_HOME)
        sim.tick(k)  # J4 brought into its limit first
        assert k == 15 and np.array_equal(sim.q, np.clip(WAM_HOME, LOWER, UPPER)) and core.status.phase == ""
        sim.tick()
        assert core.status.state == "tracking" and core.status.phase == "approach"
        n = core.status.steps
        sim.tick(n + 1)
        cmds = np.array(sim.cmds[k + 1:])  # the approach
        steps = np.abs(np.diff(np.array(sim.cmds[k:]), axis=0))
        assert np.max(steps) <= 0.3 / 500.0 + 1e-12
        assert np.max(np.abs(sim.q - sc.q0)) < 1e-12  # exactly at the scenario's start
        # the straight joint line from home passes through the pole: the path turns joint 1 aside, never near it
        assert min(core.field.hstar(q) for q in cmds[::10]) > 0.005
        # then the scenario's own task (its step count and start), not a line from wherever the arm was
        assert core.status.phase == "task" and core.status.steps == sc.steps
        assert core.status.state in ("tracking", "self_motion")
        assert np.allclose(core.traj.start.translation, sc.start.translation)
    finally:
        core.worker.stop()


def test_start_task_approach_that_collides_is_no_solution_and_holds():
    sc = load_scenario("wam_one_pole")
    # a ball around the scenario's start tip: no path can reach the start
    tip = sc.robot.tip_pose(sc.q0).translation
    sc2, core = make_start_core("wam_one_pole", [{"shape": "sphere", "radius": 0.05, "position": tip.tolist()}])
    sim = Sim(core, WAM_HOME)
    try:
        sim.tick(3 + into_limits_ticks(core, WAM_HOME))
        assert core.status.state == "no_solution" and "approach" in core.status.reason
        held = sim.q.copy()
        sim.tick(20)
        assert np.array_equal(sim.q, held) and core.status.state == "no_solution"
    finally:
        core.worker.stop()


def test_start_task_at_the_start_skips_the_approach():
    sc, core = make_start_core("wam_one_pole")
    sim = Sim(core, sc.q0)
    try:
        sim.tick(2)
        assert core.status.phase == "task" and core.status.steps == sc.steps
    finally:
        core.worker.stop()


def test_approach_waits_while_the_arm_does_not_follow():
    sc, core = make_start_core("wam_one_pole")
    sim = Sim(core, WAM_HOME)
    try:
        sim.tick(2 + into_limits_ticks(core, WAM_HOME))
        assert core.status.phase == "approach"
        stuck = sim.q.copy()
        # the driver rejects the commands (e.g. the arm is not active yet): the measured arm stays put
        for _ in range(200):
            sim.now += core.cfg.dt
            core.on_joint_state(stuck, sim.now, sim.now)
            cmd = core.tick(sim.now, sim.now)
        assert np.max(np.abs(cmd - stuck)) <= 0.03 + 0.3 / 500 + 1e-9  # the command did not run away from the arm
        assert "follow" in core.status.reason and core.status.phase == "approach"
        step_before = core.status.step
        sim.q = cmd.copy()  # the arm catches up: the approach goes on
        sim.tick(10)
        assert core.status.step > step_before and core.status.reason == ""
    finally:
        core.worker.stop()


# --- a failed decision worker does not poison later tasks ----------------------------------------------------
def _planar_start_core(worker: str, **overrides):
    """planar_point from away: an approach (0.3 rad on joint 1), then the scenario's task, its knobs and
    tolerance; 100 Hz as the scenario's dt."""
    sc = load_scenario("planar_point")
    knobs = {k: v for k, v in sc.params.__dict__.items() if k != "dt"}
    sc, core = make_start_core("planar_point", rate_hz=1.0 / sc.params.dt,
                               max_joint_velocity=float(np.min(sc.robot.velocity_limit)), decision_worker=worker,
                               goal_position_tolerance=sc.tolerance[0], goal_orientation_tolerance=sc.tolerance[1],
                               max_tracking_error=0.3, **{**knobs, **overrides})
    return sc, core, Sim(core, sc.q0 + np.array([0.3, 0.0, 0.0, 0.0]))


def _second_goal(core: ControlCore, sim: Sim) -> None:
    """A short line from where the arm is; it must run to the goal."""
    assert core.can_accept_goal() is None
    tip = core.robot.task_vector(core.robot.tip_pose(core.q_cmd))
    core.on_goal(TaskSpec(tip + np.array([0.0, -0.2, 0.0])))
    sim.tick(2)
    assert core.mode in ("tracking", "self_motion") and core.status.phase == "task"
    sim.run_until(("done", "no_solution", "fault"), 100000)
    assert (core.mode, core.status.goal_reached) == ("done", True), core.status.reason


@pytest.mark.parametrize("worker", ["thread", "process"])
def test_obstacles_update_during_the_approach_then_the_task_and_a_second_goal_succeed(worker):
    """An `obstacles` message while start_task approaches the scenario's start (no task trajectory yet) is used
    by the approach's own checks and posts no decision job (the worker had crashed on it, and its error had
    failed every later task: `no_solution: decision worker failed`)."""
    sc, core, sim = _planar_start_core(worker)
    try:
        sim.tick(20)
        assert core.status.phase == "approach" and core.mode == "tracking"
        o = core.field.obstacles[0]
        core.on_obstacles((o.position + [0.0, 0.01, 0.0]).reshape(1, 3), o.rotation.reshape(1, 3, 3))
        sim.tick(5)
        assert core.version == 1 and core.status.phase == "approach"
        time.sleep(0.5)  # time for a (wrongly) posted job to fail in the worker
        assert core.worker.error is None
        sim.run_until(("done", "no_solution", "fault"), 100000)
        assert core.status.phase == "task" and core.status.steps == sc.steps
        assert (core.mode, core.status.goal_reached) == ("done", True), core.status.reason
        assert core.status.self_motion_periods > 0
        _second_goal(core, sim)
    finally:
        core.worker.stop()


@pytest.mark.parametrize("worker", ["thread", "process"])
def test_a_failed_decision_worker_is_reset_for_the_next_task(worker):
    """A worker failure fails its own task (no_solution, holding) but not the next: a new task clears the error
    and, if the worker process died, starts a new one."""
    import os
    import signal

    sc, core, sim = _planar_start_core(worker)
    try:
        sim.run_until(("done", "no_solution", "fault"), 100000)
        assert core.mode == "done"
        if worker == "process":
            pid = core.worker._proc.pid
            os.kill(pid, signal.SIGKILL)
            for _ in range(100):
                if core.worker.error:
                    break
                time.sleep(0.05)
            assert "process ended" in core.worker.error
        else:
            core.worker.error = "RuntimeError: injected"  # what the worker records when a job raises
        tip = core.robot.task_vector(core.robot.tip_pose(core.q_cmd))
        core.on_goal(TaskSpec(tip + np.array([0.0, -0.2, 0.0])))
        sim.tick(3)
        assert core.worker.error is None and core.mode in ("tracking", "self_motion"), core.status.reason
        if worker == "process":
            assert core.worker._proc.pid != pid and core.worker._proc.poll() is None
        assert any("decision worker" in text for _, text in core.events)
        sim.run_until(("done", "no_solution", "fault"), 100000)
        assert (core.mode, core.status.goal_reached) == ("done", True), core.status.reason
        _second_goal(core, sim)
    finally:
        core.worker.stop()


# --- the measured arm: tracking error, goal_reached ---------------------------------------------------------
class LaggingSim(Sim):
    """An arm whose measured position is the command ``lag`` ticks ago plus ``offset`` (a driver's PID lag and a
    steady-state error); ``frozen``: it rejects every command (e.g. the pendant not activated) and stays put."""

    def __init__(self, core: ControlCore, q0: np.ndarray, lag: int = 0, offset=0.0) -> None:
        super().__init__(core, q0)
        self.lag, self.offset, self.frozen, self.sent = lag, np.asarray(offset, dtype=float), False, [q0.copy()]

    def tick(self, n: int = 1, fresh: bool = True) -> np.ndarray | None:
        out = None
        for _ in range(n):
            self.now += self.core.cfg.dt
            if not self.frozen:
                self.q = self.sent[max(0, len(self.sent) - 1 - self.lag)] + self.offset
            self.core.on_joint_state(self.q.copy(), self.now, self.now)
            out = self.core.tick(self.now, self.now)
            if out is not None:
                self.sent.append(out.copy())
                self.cmds.append(out.copy())
        return out


def _wam_task_core(**overrides):
    sc, core = make_core("wam_one_pole", decision_worker="thread", start_lead_steps=0, max_joint_velocity=1.0,
                         **overrides)
    return sc, core


def test_task_aborted_when_the_arm_does_not_follow_the_commands():
    """The driver rejects every command (the arm stays where it was): the controller must not run the task on
    its own commands and report done; beyond max_tracking_error it aborts the task (fault, reason), holds the
    last command, and does not resume by itself once the arm follows again; a new goal is accepted then."""
    sc, core = _wam_task_core()
    sim = LaggingSim(core, sc.q0)
    try:
        sim.tick()
        sim.frozen = True
        stuck = sim.q.copy()
        core.on_goal(TaskSpec(sc.goal, sc.steps, sc.start, sc.angle_path))
        sim.run_until(("done", "no_solution", "fault", "idle"), 400000)
        s = core.status
        assert s.state == "fault" and "not following" in s.reason and "tracking error" in s.reason, s.reason
        assert not s.goal_reached and s.step < sc.steps
        held = sim.cmds[-1].copy()
        limit = core.cfg.max_tracking_error
        assert limit < np.max(np.abs(held - stuck)) <= limit + float(np.max(core.max_step)) + 1e-12
        assert [lvl for lvl, text in core.events if "not following" in text] == ["error"]  # logged once
        assert core.can_accept_goal() and "not following" in core.can_accept_goal()  # no goal while it lags
        sim.tick(200)
        assert s.state == "fault" and np.array_equal(sim.cmds[-1], held)
        # the arm follows again (activated): it reaches the held command, and the task does not resume
        sim.frozen = False
        sim.tick(200)
        assert s.state == "fault" and np.array_equal(sim.cmds[-1], held) and np.array_equal(sim.q, held)
        assert core.can_accept_goal() is None
        assert_steps_within(np.array(sim.cmds), core.max_step)
        # a new goal runs (from the held pose, where the arm now is)
        core.on_goal(TaskSpec(core.robot.tip_pose(held) * pin.SE3(np.eye(3), np.array([0.0, 0.0, 0.02]))))
        sim.tick(2)
        assert core.mode in ("tracking", "self_motion")
        sim.run_until(("done", "no_solution", "fault"), 20000)
        assert (core.mode, s.goal_reached) == ("done", True), s.reason
    finally:
        core.worker.stop()


def test_goal_reached_and_done_come_from_the_measured_arm():
    """`done` and `goal_reached` say where the measured arm is, not where the last command is: a lagging arm
    (100 ticks behind) is waited for; an arm that settles outside the goal tolerance (a 0.02 rad steady-state error
    on joint 1, within max_tracking_error) is `done` but not `goal_reached`, with the measured error."""
    sc, core = _wam_task_core(goal_position_tolerance=0.005)
    sim = LaggingSim(core, sc.q0, lag=100)
    try:
        sim.tick()
        core.on_goal(TaskSpec(sc.goal, sc.steps, sc.start, sc.angle_path))
        sim.run_until(("done", "no_solution", "fault"), 400000)
        assert (core.mode, core.status.goal_reached) == ("done", True), core.status.reason
        n_last = next(i for i in range(len(sim.cmds) - 1, 0, -1) if np.any(sim.cmds[i] != sim.cmds[i - 1]))
        waited = len(sim.cmds) - 1 - n_last
        assert 20 <= waited <= 101, waited  # until the measured arm was within the tolerance of the goal
        e_p, _ = error_norms("pose", sc.goal, core.robot.tip_pose(sim.q))
        assert e_p <= 0.005 and core.status.position_error == pytest.approx(e_p)
    finally:
        core.worker.stop()
    sc, core = _wam_task_core(goal_position_tolerance=0.005)
    sim = LaggingSim(core, sc.q0)
    try:
        sim.tick()
        sim.offset = np.array([0.02, 0, 0, 0, 0, 0, 0])
        core.on_goal(TaskSpec(sc.goal, sc.steps, sc.start, sc.angle_path))
        sim.run_until(("done", "no_solution", "fault"), 400000)
        s = core.status
        assert s.state == "done" and not s.goal_reached, s.reason
        assert "measured tip" in s.reason and s.position_error > 0.005
        assert len(sim.cmds) > sc.steps + 5.0 * core.cfg.rate_hz  # it waited SETTLE_TIMEOUT for the arm
    finally:
        core.worker.stop()


# --- per-joint velocity limits --------------------------------------------------------------------------------
def assert_steps_within(cmds: np.ndarray, max_step: np.ndarray) -> None:
    assert np.all(np.abs(np.diff(cmds, axis=0)) <= max_step + 1e-12)


def test_per_joint_velocity_limits_keep_the_loop_equal_to_offline_algorithm_1():
    """max_joint_velocity per joint (joint 3 slower than the task wants): the planner scales its steps to each
    joint's limit (the safety filter has nothing to clip), in the loop and in the decision worker process alike,
    so the loop still executes the offline Algorithm 1 run with those limits step for step, every decision
    ready when its step comes (planned whole before moving)."""
    vmax = np.array([10.0, 10.0, 2.0, 10.0])
    sc, core = make_core("planar_point", max_joint_velocity=vmax.tolist(), start_lead_steps=10**6)
    sim = Sim(core, sc.q0)
    try:
        sim.tick()
        core.on_goal(TaskSpec(sc.goal, sc.steps, sc.start, sc.angle_path))
        sim.tick()
        offline_pl = sc.planner()
        offline_pl.step_limit = core.planner.step_limit.copy()
        assert np.all(offline_pl.step_limit <= vmax * sc.params.dt) and offline_pl.step_limit[2] < 0.02
        offline = run(offline_pl, sc.q0)
        assert offline.limited_steps > 0  # the limit binds
        sim.run_until(("done", "no_solution"), 400000)
        cmds = np.array(sim.cmds)
        assert_steps_within(cmds, vmax * sc.params.dt)
        assert np.max(np.abs(np.diff(cmds, axis=0))[:, 2]) > 0.99 * 0.02  # joint 3 ran at its limit
        moved = np.concatenate([[True], np.any(np.diff(cmds, axis=0) != 0, axis=1)])
        executed = cmds[moved]
        n = len(offline.q)
        assert len(executed) >= n - 1
        assert np.max(np.abs(executed[:n] - offline.q[:len(executed[:n])])) == 0.0
        s = core.status
        assert s.commands_filtered == 0 and s.decision_wait_ticks == 0
        assert s.self_motion_periods == len(offline.self_motion) > 0
    finally:
        core.worker.stop()


def test_approach_keeps_every_joint_within_its_own_velocity_limit():
    sc, core = make_start_core("wam_one_pole", max_joint_velocity=[0.1, 0.5, 0.6, 0.6, 1.0, 1.0, 1.0])
    sim = Sim(core, WAM_HOME)
    try:
        k = into_limits_ticks(core, WAM_HOME)  # J4 brought into its limit at its own 0.6 rad/s first
        sim.tick(2 + k)
        assert core.status.phase == "approach"
        sim.tick(core.status.steps + 1)
        assert np.max(np.abs(sim.q - sc.q0)) < 1e-12 and core.status.phase == "task"
        assert_steps_within(np.array(sim.cmds[:k + 1]), core.max_step)
        steps = np.abs(np.diff(np.array(sim.cmds[k:]), axis=0))
        assert np.all(steps <= np.array([0.1, 0.3, 0.3, 0.3, 0.3, 0.3, 0.3]) / 500 + 1e-12)
        assert np.max(steps[:, 0]) > 0.99 * 0.1 / 500  # joint 1 (it turns aside to pass the pole) at its limit
    finally:
        core.worker.stop()


# --- the first command outside the limits: brought in at the velocity limit -------------------------------------
def test_first_command_outside_the_limits_is_the_measurement_then_brought_in_at_the_velocity_limit():
    """The WAM's home pose rests J4 = 3.13 past the 3.1 limit (here J2 below its limit and J7 a hair past its own
    too): the first command is the measured position exactly, then each joint out there moves straight in at
    its own max_step per tick (monotonically, never farther out), reaching its limit exactly after
    ceil(excess / max_step) ticks, and stays inside; the others hold. Said once: diagnostics reason and value, one
    log line. A goal that arrives meanwhile waits and starts once every joint is inside."""
    vmax = np.array([0.5, 0.5, 0.6, 0.6, 1.0, 1.0, 1.0])
    sc, core = make_core("wam_one_pole", max_joint_velocity=vmax.tolist())  # 500 Hz; no start_task: idle
    q0 = WAM_HOME.copy()
    q0[1] = LOWER[1] - 0.0173
    q0[6] = UPPER[6] + 0.0005
    sim = Sim(core, q0)
    try:
        first = sim.tick()
        assert np.array_equal(first, q0)
        s = core.status
        ms = core.max_step
        excess = np.abs(np.clip(q0, LOWER, UPPER) - q0)
        n = np.ceil(excess / ms).astype(int)
        assert n.tolist() == [0, 18, 0, 25, 0, 0, 1] and into_limits_ticks(core, q0) == 25
        assert s.first_command_clip == pytest.approx(0.03)
        assert s.reason.startswith("measured position outside the joint limits by 0.03 rad"), s.reason
        assert "wam_j4 3.13 > 3.1" in s.reason and "wam_j2" in s.reason and "wam_j7" in s.reason
        assert "over 25 ticks" in s.reason
        sim.tick(3)
        goal = TaskSpec(core.robot.tip_pose(np.clip(q0, LOWER, UPPER)) * pin.SE3(np.eye(3), np.array([0, 0, 0.02])))
        core.on_goal(goal)
        assert core.can_accept_goal() is None  # accepted, it waits
        sim.tick(25 - 3)
        cmds = np.array(sim.cmds)
        assert len(cmds) == 26 and core.mode == "idle" and s.goals_accepted == 0  # the goal waited
        assert_steps_within(cmds, ms)
        out = np.maximum(LOWER - cmds, 0.0) + np.maximum(cmds - UPPER, 0.0)  # how far outside, per tick and joint
        assert np.all(np.diff(out, axis=0) <= 0)  # never farther out, monotonically in
        for j in range(7):
            if n[j] == 0:
                assert np.all(cmds[:, j] == q0[j])  # inside: held
                continue
            # moving in (the other way is never taken), at full max_step until the last, partial step
            d = np.diff(cmds[:, j])
            assert np.all(np.sign(d[:n[j]]) == np.sign(np.clip(q0[j], LOWER[j], UPPER[j]) - q0[j]))
            assert np.allclose(np.abs(d[:n[j] - 1]), ms[j], rtol=0, atol=1e-12)
            assert np.all(out[:n[j], j] > 0) and np.all(out[n[j]:, j] == 0)  # in after exactly n[j] ticks
            assert np.all(cmds[n[j]:, j] == np.clip(q0[j], LOWER[j], UPPER[j]))  # at the limit, and stays
        assert np.all(cmds[-1] >= LOWER) and np.all(cmds[-1] <= UPPER)
        assert s.commands_filtered == 0
        assert s.state == "idle" and "brought in" in s.reason
        sim.tick()  # every joint is inside: the waiting goal starts
        assert s.goals_accepted == 1 and core.mode in ("tracking", "self_motion") and s.phase == "task"
        assert [lvl for lvl, text in core.events if "outside the joint limits" in text] == ["warn"]
        assert_steps_within(np.array(sim.cmds), ms)
    finally:
        core.worker.stop()
    sc, core = make_core("planar_point")
    sim = Sim(core, sc.q0)
    try:
        sim.tick(3)
        assert core.status.first_command_clip == 0.0 and "outside" not in core.status.reason
        assert not core.events
    finally:
        core.worker.stop()


def test_bringing_the_first_command_in_pauses_on_stale_states():
    sc, core = make_core("wam_one_pole")
    sim = Sim(core, WAM_HOME)
    try:
        k = into_limits_ticks(core, WAM_HOME)
        assert k > 5
        sim.tick(5)  # the first command and 4 steps in
        held = sim.q.copy()
        assert UPPER[3] < held[3] < WAM_HOME[3]
        sim.now += 1.0  # the last state is older than state_timeout: fault, holding
        sim.tick(20, fresh=False)
        assert core.status.state == "fault" and np.array_equal(sim.q, held)
        assert all(np.array_equal(c, held) for c in sim.cmds[5:])
        sim.tick(k - 5)  # fresh again: it goes on, k steps in all
        assert core.status.state == "idle" and UPPER[3] < sim.q[3]
        sim.tick()
        assert sim.q[3] == UPPER[3]
        assert_steps_within(np.array(sim.cmds), core.max_step)
    finally:
        core.worker.stop()


def test_first_measured_position_farther_out_than_the_slack_waits():
    sc, core = make_core("wam_one_pole")
    q = WAM_HOME.copy()
    q[3] = UPPER[3] + LIMIT_SLACK + 0.01
    try:
        core.on_joint_state(q, 1.0, 1.0)
        assert core.tick(1.001) is None
        assert core.status.state == "waiting_for_state" and "outside the joint limits" in core.status.reason
        assert core.q_cmd is None and core.can_accept_goal() is not None
        core.on_joint_state(WAM_HOME, 1.002, 1.002)  # within the slack: taken as it is
        assert np.array_equal(core.tick(1.003), WAM_HOME)
    finally:
        core.worker.stop()


# --- host speed -----------------------------------------------------------------------------------------------
def test_host_speed_check_passes_below_half_the_period():
    assert host_speed_check({"p99": 0.9e-3, "median": 0.3e-3}, 500.0) is None
    assert host_speed_check({"p99": 1.0e-3}, 500.0) is None  # exactly half the 2 ms period
    assert host_speed_check({"p99": 40e-6}, 5000.0) is None


def test_host_speed_check_names_a_rate_the_host_can_hold():
    why = host_speed_check({"p99": 1.9e-3, "median": 0.8e-3}, 500.0)
    assert why == ("this host's control step p99 is 1.9 ms, over half the 2.0 ms period at 500 Hz: it can hold "
                   "about 260 Hz (set rate_hz <= 260)")
    assert "41 Hz" in host_speed_check({"p99": 0.012}, 100.0)  # floor(0.5 / 0.012) = 41
    assert "1200 Hz" in host_speed_check({"p99": 0.4e-3}, 2000.0)  # 1250 -> 1200
    assert "cannot hold" in host_speed_check({"p99": 0.7}, 500.0)
    assert "could not be timed" in host_speed_check({"p99": math.nan}, 500.0)


@settings(max_examples=300, deadline=None)
@given(p99=hs.floats(1e-6, 0.4), rate=hs.floats(1.0, 5000.0))
def test_host_speed_check_rate_named_passes_its_own_check(p99, rate):
    why = host_speed_check({"p99": p99}, rate)
    if p99 <= 0.5 / rate:
        assert why is None
        return
    assert why and "\n" not in why
    hold = int(why.rsplit("rate_hz <= ", 1)[1].rstrip(")"))
    assert host_speed_check({"p99": p99}, hold) is None  # the rate it names is one it holds
    assert hold > 0.5 / p99 - max(1.0, 0.1 * 0.5 / p99)  # rounded down to a nice number, not far


@pytest.mark.parametrize("shapes, count", [
    ([], 1),  # no shapes: a pole beside the arm
    (["{shape: cylinder, radius: 0.01, length: 0.7}"], 1),  # no pose: placed beside the arm
    (["{shape: cylinder, radius: 0.01, length: 0.7, bottom: [0.25, 0.1, 0.0]}",
      "{shape: cylinder, radius: 0.01, length: 0.7, bottom: [0.25, -0.1, 0.0]}"], 2),  # as configured
])
def test_measure_step_cost_gives_finite_figures_for_the_wam(shapes, count):
    """No assertion on the figures' size: wall-clock times depend on the machine and its load."""
    cfg, robot = ControllerConfig.from_params({"obstacle_shapes": shapes,
                                               "max_joint_velocity": [0.5, 0.5, 0.6, 0.6, 1.0, 1.0, 1.0]})
    vel = robot.velocity_limit
    cost = measure_step_cost(cfg, robot, steps=60)
    for key in ("median", "p99", "mean", "max", "cpu_median", "cpu_p99"):
        assert math.isfinite(cost[key]) and cost[key] > 0, (key, cost)
    assert cost["median"] <= cost["p99"] <= cost["max"]
    assert cost["steps"] == 60 and cost["obstacles"] == count
    assert np.array_equal(robot.velocity_limit, vel)  # the robot is not changed
    why = host_speed_check(cost, cfg.rate_hz)
    assert why is None or "rate_hz <=" in why


def test_measure_step_cost_on_another_robot():
    cfg, robot = ControllerConfig.from_params({"robot": "planar4"})
    cost = measure_step_cost(cfg, robot, steps=30)
    assert all(math.isfinite(cost[k]) and cost[k] > 0 for k in ("median", "p99"))
