"""A stream of obstacle poses in the controller (issue 12, item 2; ``obstacle_stream``): ``wam_one_pole_moving``
through the state machine on a simulated clock, the pole's poses arriving at ~30 Hz as a tracker would report
them. The plan is re-made only when the pole is more than ``obstacle_recheck_tolerance`` from what it assumed, and
the task still reaches its goal clear of the moving pole (offline cts_sim: success, min clearance 0.0165 m).
"""
from __future__ import annotations

import numpy as np

from cts_ros.controller.approach import TaskSpec
from cts_ros.controller.config import ControllerConfig
from cts_ros.controller.core import ControlCore
from cts_ros.controller.status import Mode
from cts_ros.core.distance import DistanceField
from cts_ros.core.model import load_robot
from cts_ros.core.scenario import load_scenario

REPORT_EVERY = 17  # ticks between reports: ~29 Hz at 500 Hz


def test_moving_pole_stream_replans_only_off_the_assumption_and_the_task_succeeds():
    sc = load_scenario("wam_one_pole_moving")
    knobs = {k: v for k, v in sc.params.__dict__.items() if k != "dt"}
    shapes = [{**o.shape_dict(), "position": o.position.tolist()} for o in sc.obstacles]
    cfg, robot = ControllerConfig.from_params({"robot": "wam7", "rate_hz": 1.0 / sc.params.dt,
                                               "obstacle_shapes": shapes, "max_joint_velocity": 1.0, **knobs})
    core = ControlCore(cfg, robot, lambda: load_robot("wam7"), sim_time=True)
    world = sc.world(sc.params.dt)
    truth = DistanceField.from_params(robot, list(sc.obstacles), sc.params)
    rot = np.array([o.rotation for o in sc.obstacles])
    q, now, hmin = sc.q0.copy(), 100.0, np.inf
    try:
        core.on_joint_state(q.copy(), now, now)
        core.tick(now, now)
        core.on_goal(TaskSpec(sc.goal, sc.steps, sc.start, sc.angle_path))
        for k in range(4 * sc.steps):
            now += sc.params.dt
            core.on_joint_state(q.copy(), now, now)
            if k % REPORT_EVERY == 0:  # the pole where it is at the task's time
                core.on_obstacles(world.positions(core.t * sc.params.dt), rot)
            out = core.tick(now, now)
            if out is not None:
                q = out
            truth.set_obstacle_poses(world.positions(core.t * sc.params.dt))
            hmin = min(hmin, truth.evaluate(q, "none").hstar)
            if core.mode in (Mode.DONE, Mode.NO_SOLUTION, Mode.FAULT):
                break
        s = core.status
        assert core.mode == Mode.DONE and s.goal_reached, s.reason
        assert hmin > sc.params.collision_margin + cfg.stop_clearance
        assert s.self_motion_periods > 0 and s.rechecks > 0
        # most reports are within the tolerance of the plan's assumption: they do not void it
        assert s.obstacle_updates_kept > 0 and core.plan_version < core.version
    finally:
        core.stop_workers()
