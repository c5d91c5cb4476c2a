"""The controller's state machine on a simulated clock, for the tests in test/controller/: a ControlCore built
from a bundled scenario, and ideal or lagging arms that answer each tick (no DDS)."""
from __future__ import annotations

import time

import numpy as np

from cts_ros.controller.approach import scenario_start
from cts_ros.controller.config import ControllerConfig
from cts_ros.controller.core import ControlCore
from cts_ros.core.model import load_robot
from cts_ros.core.scenario import load_scenario

WAM = [f"wam_j{i}" for i in range(1, 8)]
_wam = load_robot("wam7")
LOWER, UPPER = _wam.lower, _wam.upper
WAM_HOME = np.array([0.0, -2.0, 0.0, 3.13, 0.0, 0.0, 0.0])  # where the (simulated) WAM starts; J4 past 3.1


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


def into_limits_ticks(core: ControlCore, q: np.ndarray) -> int:
    """Ticks after the first command (the measured q) that bring a q outside the joint limits inside, at each
    joint's max_step: ceil(excess / max_step) of the slowest joint (0 if q is inside)."""
    excess = np.abs(np.clip(q, core.lower, core.upper) - q)
    return int(np.max(np.ceil(excess / core.max_step)))


def make_start_core(scenario: str, obstacles: list[dict] | None = None, **overrides):
    sc = load_scenario(scenario)
    shapes = obstacles if obstacles is not None else [
        {**o.shape_dict(), "position": o.position.tolist()} for o in sc.obstacles]
    values = {"robot": sc.robot.name, "rate_hz": 500.0, "obstacle_shapes": shapes, "approach_velocity": 0.3,
              "decision_worker": "thread", **overrides}
    cfg, robot = ControllerConfig.from_params(values)
    core = ControlCore(cfg, robot, lambda: load_robot(sc.robot.name),
                       lambda q: scenario_start(robot, sc, q))
    return sc, core


def assert_steps_within(cmds: np.ndarray, max_step: np.ndarray) -> None:
    assert np.all(np.abs(np.diff(cmds, axis=0)) <= max_step + 1e-12)
