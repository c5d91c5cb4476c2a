"""What the recording shows: the measured clearance, task error and final pose computed from the recorded joint
states (not the controller's word), the controller's figures from its ``~/status`` and the driver's from its
diagnostics, and the plots of the run on its simulated-time axis."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..cli.common import diag_float
from ..names import JOINT_COMMANDS, JOINT_STATES, OBSTACLES
from .recorder import Recording

PLOT_DT = 0.02  # s, the plots' time grid


def _series(rec: Recording, names: list[str]):
    """(state times, measured q in the order ``names``, command times, commanded q) from the recording, in s of
    simulated time."""
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    ts, qs = [], []
    idx = None
    for t, data in rec.raw[JOINT_STATES]:
        m = deserialize_message(data, JointState)
        if idx is None or len(m.name) != len(idx[1]):
            try:
                idx = ([list(m.name).index(n) for n in names], list(m.name))
            except ValueError:
                continue
        stamp = m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec
        ts.append(stamp if stamp > 0 else t * 1e-9)
        qs.append(np.asarray(m.position, dtype=float)[idx[0]])
    tc, qc = [], []
    for t, data in rec.raw[JOINT_COMMANDS]:
        m = deserialize_message(data, Float64MultiArray)
        if len(m.data) == len(names):
            tc.append(t * 1e-9)
            qc.append(np.asarray(m.data, dtype=float))
    return (np.array(ts), np.array(qs).reshape(-1, len(names)), np.array(tc), np.array(qc).reshape(-1, len(names)))


def _obstacle_track(rec: Recording) -> tuple[np.ndarray, list[np.ndarray]]:
    """The recorded obstacle poses (the demo's own for a still scenario, obstacle_player's for a moving one):
    (stamps in s, ascending; positions (k, 3) each). Sorted by stamp: messages can arrive out of order."""
    from geometry_msgs.msg import PoseArray
    from rclpy.serialization import deserialize_message

    ts, ps = [], []
    for t, data in rec.raw.get(OBSTACLES, []):
        m = deserialize_message(data, PoseArray)
        ts.append(t * 1e-9)
        ps.append(np.array([[p.position.x, p.position.y, p.position.z] for p in m.poses], dtype=float))
    order = np.argsort(np.array(ts), kind="stable")
    return np.array(ts)[order], [ps[i] for i in order]


def _poses_at(track, times: np.ndarray, initial: np.ndarray) -> np.ndarray:
    """(len(times), k, 3): the obstacles' centres at each time, the newest recorded poses at or before it (what
    the controller had then), ``initial`` (the scenario's) before the first. A message with another count of
    poses than the scenario has obstacles (refused by the controller too) is skipped."""
    t_obs, p_obs = track
    ok = [i for i, p in enumerate(p_obs) if p.shape == initial.shape]
    t_ok = t_obs[ok] if len(ok) else np.zeros(0)
    out = np.empty((len(times), *initial.shape))
    for n, t in enumerate(times):
        i = int(np.searchsorted(t_ok, t, side="right")) - 1 if len(t_ok) else -1
        out[n] = p_obs[ok[i]] if i >= 0 else initial
    return out


def _clearances(field_, qs: np.ndarray, ts: np.ndarray, poses: np.ndarray, attr: str = "hstar") -> np.ndarray:
    """H* (or the per-link distances, ``attr='d'``) of each q against the obstacles at its time (``poses``, from
    ``_poses_at``). The field is moved only where the poses change (a still scenario: never)."""
    out = []
    last = None
    for q, p in zip(qs, poses):
        if last is None or not np.array_equal(p, last):
            field_.set_obstacle_poses(p)
            last = p
        out.append(field_.hstar(q) if attr == "hstar" else field_.evaluate(q, "none").d)
    return np.array(out)


def track_summary(track, initial: np.ndarray) -> dict | None:
    """What the recording says about moving obstacles, for summary.json: None if no recorded pose differs from
    the scenario's (a still scenario). Else the messages, the first and last stamps and poses, and each
    obstacle's largest displacement from its first recorded pose (m)."""
    t_obs, p_obs = track
    ok = [i for i, p in enumerate(p_obs) if p.shape == initial.shape]
    if not ok:
        return None
    P = np.array([p_obs[i] for i in ok])
    if not np.any(np.abs(P - initial[None]) > 0.0):
        return None
    disp = np.linalg.norm(P - P[0][None], axis=2).max(axis=0)
    return {"messages": len(ok), "t_first": float(t_obs[ok[0]]), "t_last": float(t_obs[ok[-1]]),
            "first": P[0].tolist(), "last": P[-1].tolist(), "max_displacement": disp.tolist()}


def task_steps(tc: np.ndarray, qc: np.ndarray, ctl: list[tuple[float, dict]], t_end: float) -> slice | None:
    """The joint_commands (indices) of the task's steps: from where the task started to the last command that
    moves before ``t_end`` (its end in ``~/status``), the commands holding the start before the first step and the
    goal after the last left out, so that, as in cts_sim's path, the start from rest and the stop are not samples
    of the path's smoothness. None without a task or a moving command in it.

    ``~/status`` comes at about 10 Hz and shows a task first some steps in (its ``task_step``): the task started
    ``task_step`` ticks before that sample, or later if the loop waited (decision waits), never earlier."""
    first = next(((t, d) for t, d in ctl if d.get("phase") == "task"), None)
    if first is None or len(tc) < 3:
        return None
    tick = float(np.median(np.diff(tc))) or 0.002
    start = first[0] - int(diag_float(first[1], "task_step", 0)) * tick
    end = t_end if math.isfinite(t_end) else tc[-1]
    idx = np.flatnonzero((tc >= start - 0.5 * tick) & (tc <= end + 0.5 * tick))
    if len(idx) < 2:
        return None
    moves = np.flatnonzero(np.any(np.diff(qc[idx], axis=0) != 0.0, axis=1))
    if not len(moves):
        return None
    return slice(int(idx[moves[0]]), int(idx[moves[-1] + 1]) + 1)


def _task_path(tc: np.ndarray, qc: np.ndarray, span: slice | None, periods: list[dict],
               ctl_times: np.ndarray) -> tuple[np.ndarray, list[dict], int] | None:
    """The commands ``span`` (``task_steps``), the self-motion periods as indices on them, and the status interval
    in ticks; None without a span or with fewer than 4 commands in it.

    The periods come from ``~/status`` (about 10 Hz), so a switch is known only to within one status interval: a
    period is taken to start half an interval before its first sample and to end half one after its last."""
    if span is None or span.stop - span.start < 4:
        return None
    tt = tc[span]
    dt_status = float(np.median(np.diff(ctl_times))) if len(ctl_times) > 2 else 0.1
    tick = float(np.median(np.diff(tt)))
    per_status = int(math.ceil(dt_status / tick)) if tick > 0 else 50
    steps = [{"start": int(np.searchsorted(tt, p["t_start"] - dt_status / 2)),
              "end": int(np.searchsorted(tt, p["t_end"] + dt_status / 2)) - 1, "behavior": p["behavior"]}
             for p in periods if p["t_end"] >= tt[0] - dt_status and p["t_start"] <= tt[-1] + dt_status]
    return qc[span], [p for p in steps if p["end"] >= p["start"]], per_status


def path_smoothness(path: tuple[np.ndarray, list[dict], int] | None, blend_window: int = 0,
                    source: str = "joint_commands") -> dict:
    """``core.smoothness`` of the task's commanded steps (``_task_path``), one command per control tick: per step,
    as cts_sim's. The window that counts as at a switch is cts_sim's
    (SWITCH_WINDOW, or twice ``blend_window`` with ``self_motion_blend: smooth``, ``blend_window`` > 0) widened by
    two status intervals, the uncertainty of where a switch is.

    Returns:
        ``{"source", "window", "steps", **smoothness(...)}``; {} without a path.
    """
    from ..core.smoothness import SWITCH_WINDOW, smoothness

    if path is None:
        return {}
    q, steps, per_status = path
    window = max(SWITCH_WINDOW, 2 * blend_window) + 2 * per_status
    return {"source": f"{source}, task steps", "window": window, "steps": len(q), **smoothness(q, steps, window)}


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
            b = int(diag_float(d, "behavior", 0))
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


def analyse(rec: Recording, scenario, out: Path, plots: bool = True, blend_window: int = 0) -> dict:
    """The run's figures (the keys of summary.json); with ``plots``, its PNG plots into ``out``. ``blend_window``:
    the controller's with ``self_motion_blend: smooth``, 0 with ``none`` (the smoothness's switch window)."""
    from ..core.distance import DistanceField

    robot = scenario.robot
    names = list(robot.joint_names)
    ts, qs, tc, qc = _series(rec, names)
    field_ = DistanceField(robot, scenario.obstacles)
    res: dict = {"joint_states": len(ts), "joint_commands": len(tc)}
    if len(ts) == 0:
        return res
    # clearance from what the arm reported, by the demo itself (not the controller's word)
    track = _obstacle_track(rec)
    initial = np.array([o.position for o in scenario.obstacles], dtype=float).reshape(-1, 3)
    h = _clearances(field_, qs, ts, _poses_at(track, ts, initial))
    moved = track_summary(track, initial)
    if moved is not None:
        res["obstacle_track"] = moved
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
    res["goal_reached"] = last.get("goal_reached") is True
    res["goal_status"] = (last.get("goal") or {}).get("status", "")  # the controller's goal lifecycle: succeeded ...
    res["final_position_error"] = diag_float(last, "position_error")
    res["final_orientation_error"] = diag_float(last, "orientation_error")
    res["self_motion_periods"] = int(diag_float(last, "self_motion_periods", 0))
    periods = _self_motion_periods(rec.ctl)
    res["periods"] = [(round(p["t_start"], 2), round(p["t_end"], 2), p["behavior"]) for p in periods]
    ctl_t = np.array([t for t, _ in rec.ctl])
    cmd_path = _task_path(tc, qc, task_steps(tc, qc, rec.ctl, t_end), periods, ctl_t)
    sm = path_smoothness(cmd_path, blend_window)
    if sm:
        res["smoothness"] = sm
    # not of the measured joint states: they are encoder counts (one count ~3e-5..1e-4 rad on the WAM), and a
    # second difference per tick is then the quantization's, 1e-4 and more, not the motion's
    ctl_vals = [d for _, d in rec.ctl if d.get("state") in ("tracking", "self_motion")]
    res["loop_period_mean_ms"] = float(np.nanmean([diag_float(d, "loop_period_mean_ms") for d in ctl_vals])) \
        if ctl_vals else math.nan
    res["loop_period_max_ms"] = max((diag_float(d, "loop_period_max_ms", 0.0) for d in ctl_vals), default=math.nan)
    res["loop_compute_max_ms"] = max((diag_float(d, "loop_compute_max_ms", 0.0) for d in ctl_vals), default=math.nan)
    for k in ("overruns", "skipped_ticks", "decision_wait_ticks", "rejected_obstacles", "commands_filtered"):
        res[k] = int(diag_float(last, k, 0))
    dl = rec.drv[-1][1] if rec.drv else {}
    res["driver_state"] = dl.get("state", "?")
    res["driver_rate_hz"] = float(np.nanmean([diag_float(d, "rate_measured_hz") for _, d in rec.drv[2:]] or [math.nan]))
    res["driver_cycle_p99_us"] = max((diag_float(d, "cycle_time_p99_us", 0.0) for _, d in rec.drv), default=math.nan)
    for k in ("rejected_commands", "missed_replies", "overruns"):
        res["driver_" + k] = int(diag_float(dl, k, 0))
    if plots:
        _plots(out, robot, scenario, field_, ts, qs, tc, qc, rec, periods, t_task, t_end, track, initial,
               moved is not None)
        if sm:
            from .. import plots as plots_

            plots_.plot_acceleration(out / "acceleration.png", cmd_path[0], cmd_path[1], sm,
                                     f"{scenario.name}, full stack, commanded")
    return res


def _plots(out: Path, robot, scenario, field_, ts, qs, tc, qc, rec, periods, t_task, t_end, track, initial,
           obstacles_move: bool) -> None:
    from .. import plots

    grid = np.arange(0.0, ts[-1], PLOT_DT)
    if len(grid) < 3:
        return
    qg = np.column_stack([np.interp(grid, ts, qs[:, j]) for j in range(qs.shape[1])])
    sm = [{"start": int(p["t_start"] / PLOT_DT), "end": int(p["t_end"] / PLOT_DT), "behavior": p["behavior"]}
          for p in periods]
    title = f"{scenario.name} through the full stack"
    pg = _poses_at(track, grid, initial)
    d = _clearances(field_, qg, grid, pg, "d")
    # a moving scenario: the clearance is against the pole where it was at each time; its travel on a second axis
    travel = np.linalg.norm(pg - pg[0][None], axis=2) if obstacles_move else None
    against = " (against the recorded obstacle poses)" if obstacles_move else ""
    plots.plot_distances(out / "distances.png", d, scenario.params.h_threshold, sm, title + ": d_i and H*" + against,
                         x=grid, xlabel="time [s]", obstacle_travel=travel)
    if rec.ctl:
        tt = np.array([t for t, _ in rec.ctl])
        # hold each diagnostics value until the next (10 Hz) onto the plot grid
        k = np.clip(np.searchsorted(tt, grid, side="right") - 1, 0, len(tt) - 1)
        gh = np.array([diag_float(rec.ctl[i][1], "gamma_h") for i in k])
        gs = np.array([diag_float(rec.ctl[i][1], "gamma_s") for i in k])
        moving = np.array([rec.ctl[i][1].get("state") in ("tracking", "self_motion")
                           and rec.ctl[i][1].get("phase") == "task" for i in k])
        gh[~moving] = np.nan
        gs[~moving] = np.nan
        plots.plot_indicators(out / "indicators.png", gh, gs, sm, title + ": Gamma_h, Gamma_s (task phase)",
                              x=grid, xlabel="time [s]")
    plots.plot_joints(out / "joints.png", qg, list(robot.joint_names), title + ": joints (approach, then task)",
                      q_cmd=qc if len(qc) else None, x=grid, x_cmd=tc if len(tc) else None, xlabel="time [s]")
    sel = (grid >= t_task) & (grid <= t_end) if math.isfinite(t_task) else np.ones(len(grid), bool)
    if sel.sum() < 2:
        sel = np.ones(len(grid), bool)
    qt = qg[sel]
    # a moving scenario: the obstacles' recorded path over the same window, each arm snapshot's pole pose marked
    plots.plot_snapshots(out / "snapshots.png", robot, qt, scenario.obstacles, plots.tip_path(robot, qt),
                         title + (": task phase (measured)" if math.isfinite(t_task) else ": measured"),
                         tracks=pg[sel] if obstacles_move else None)

