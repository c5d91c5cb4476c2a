"""PNG plots of a run (offline or recorded): distances, indicators, joints, arm snapshots. matplotlib, Agg."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pinocchio as pin  # noqa: E402

from .core.distance import Obstacle  # noqa: E402
from .core.model import Robot  # noqa: E402


def _shade_self_motion(ax, periods: list[dict], x_scale: float = 1.0) -> None:
    for p in periods:
        color = "tab:green" if p.get("behavior") == 1 else "tab:orange"
        ax.axvspan(p["start"] * x_scale, (p["end"] + 1) * x_scale, color=color, alpha=0.12, lw=0)


def plot_distances(path: Path, d: np.ndarray, h_th: float, periods: list[dict], title: str,
                   x: np.ndarray | None = None, xlabel: str = "step",
                   obstacle_travel: np.ndarray | None = None) -> None:
    """d_i(t) per link with H_th (the paper's Figs. 4 and 9); shaded: self motion (green (1), orange (2)).
    ``obstacle_travel`` (T, k): moving obstacles' distance from their first pose, on a second axis (grey dotted),
    so that a clearance against a moving obstacle shows when and how far it moved."""
    x = np.arange(len(d)) if x is None else x
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for i in range(d.shape[1]):
        if np.all(np.isfinite(d[:, i])):
            ax.plot(x, d[:, i], lw=1.2, label=f"d{i + 1}")
    ax.plot(x, d.min(axis=1), "k--", lw=1.0, label="H*")
    ax.axhline(h_th, color="r", ls=":", label="H_th")
    ax.axhline(0.0, color="k", lw=0.5)
    _shade_self_motion(ax, periods, 1.0 if xlabel == "step" else float(x[1] - x[0]) if len(x) > 1 else 1.0)
    top = min(np.nanmax(d[np.isfinite(d)]) if np.isfinite(d).any() else 1.0, 6 * h_th)
    ax.set_ylim(min(-0.05 * h_th, float(np.nanmin(d))), top)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("distance to obstacles")
    ax.set_title(title)
    ax.legend(ncol=4, fontsize=8)
    if obstacle_travel is not None:
        travel = np.asarray(obstacle_travel, dtype=float).reshape(len(x), -1)
        ax2 = ax.twinx()
        for k in range(travel.shape[1]):
            if np.ptp(travel[:, k]) > 0:
                ax2.plot(x, travel[:, k], ":", color="0.4", lw=1.2, label=f"obstacle {k + 1} travel")
        ax2.set_ylabel("obstacle travel from its first pose [m]", color="0.4")
        ax2.set_ylim(bottom=0.0)
        ax2.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_indicators(path: Path, gamma_h: np.ndarray, gamma_s: np.ndarray, periods: list[dict], title: str,
                    x: np.ndarray | None = None, xlabel: str = "step") -> None:
    """Gamma_h and Gamma_s over time (Figs. 5, 8, 11)."""
    x = np.arange(len(gamma_h)) if x is None else x
    fig, ax = plt.subplots(figsize=(8, 4))
    ax.plot(x, gamma_h, label="Gamma_h (task motion)")
    ax.plot(x, gamma_s, label="Gamma_s (self motion)")
    ax.axhline(0.0, color="k", lw=0.5)
    _shade_self_motion(ax, periods, 1.0 if xlabel == "step" else float(x[1] - x[0]) if len(x) > 1 else 1.0)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("dH*/dt per step")
    ax.set_title(title)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_joints(path: Path, q: np.ndarray, names: list[str], title: str, q_cmd: np.ndarray | None = None,
                x: np.ndarray | None = None, x_cmd: np.ndarray | None = None, xlabel: str = "step") -> None:
    """Joint angles (Fig. 7); with q_cmd, commanded (dashed) against measured."""
    x = np.arange(len(q)) if x is None else x
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for j in range(q.shape[1]):
        line, = ax.plot(x, q[:, j], lw=1.2, label=names[j])
        if q_cmd is not None:
            ax.plot(x_cmd, q_cmd[:, j], ls="--", lw=0.9, color=line.get_color())
    ax.set_xlabel(xlabel)
    ax.set_ylabel("joint angle [rad]")
    ax.set_title(title + (" (dashed: commanded)" if q_cmd is not None else ""))
    ax.legend(ncol=4, fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _chain_points(robot: Robot, q: np.ndarray) -> np.ndarray:
    pin.forwardKinematics(robot.model, robot.data, q)
    pin.updateFramePlacements(robot.model, robot.data)
    pts = [robot.data.oMi[j].translation.copy() for j in range(1, robot.model.njoints)]
    pts.append(robot.data.oMf[robot.tip_id].translation.copy())
    base = robot.model.frames[robot.model.getFrameId(robot.base_frame)].placement.translation \
        if robot.model.existFrame(robot.base_frame) else np.zeros(3)
    return np.vstack([base, np.array(pts)])


def _draw_obstacle_2d(ax, obs: Obstacle, axes: tuple[int, int], alpha_scale: float = 1.0) -> None:
    a, b = axes
    p = obs.position
    if obs.shape == "point":
        ax.plot(p[a], p[b], "kx", ms=9, mew=2, alpha=alpha_scale)
    elif obs.shape == "sphere":
        ax.add_patch(plt.Circle((p[a], p[b]), obs.radius, color="k", alpha=0.4 * alpha_scale))
    elif obs.shape == "cylinder":
        axis = obs.rotation[:, 2] * obs.length / 2
        e0, e1 = p - axis, p + axis
        if abs(e1[a] - e0[a]) + abs(e1[b] - e0[b]) < 1e-9:
            ax.add_patch(plt.Circle((p[a], p[b]), obs.radius, color="k", alpha=0.6 * alpha_scale))
        else:
            ax.plot([e0[a], e1[a]], [e0[b], e1[b]], "k-", lw=max(2.0, obs.radius * 400), alpha=0.6 * alpha_scale)
    else:
        half = np.array(obs.size) / 2
        corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * half
        c = corners @ obs.rotation.T + p
        ax.fill(c[[0, 2, 6, 4], a], c[[0, 2, 6, 4], b], color="k", alpha=0.3 * alpha_scale)


def plot_snapshots(path: Path, robot: Robot, q: np.ndarray, obstacles: list[Obstacle], tip_path: np.ndarray,
                   title: str, count: int = 8, tracks: np.ndarray | None = None) -> None:
    """Arm snapshots with the end-effector path and the obstacles (Figs. 3, 6, 10).
    Planar: one x-y view. Spatial: x-y (top), x-z and y-z views. ``tracks`` (T, k, 3): moving obstacles' centres
    over the same span as ``q``, drawn as grey dotted lines with a dot where each was at each arm snapshot (the
    snapshot's colour); the obstacles drawn at their first pose (faint) and at their last."""
    idx = np.linspace(0, len(q) - 1, count).astype(int)
    cmap = plt.get_cmap("viridis")
    views = [(0, 1)] if robot.task == "planar" else [(0, 1), (0, 2), (1, 2)]
    labels = "xyz"
    fig, axes = plt.subplots(1, len(views), figsize=(5.5 * len(views), 5.2))
    axes = np.atleast_1d(axes)
    chains = [_chain_points(robot, q[i]) for i in idx]
    for ax, (a, b) in zip(axes, views):
        for k, pts in enumerate(chains):
            ax.plot(pts[:, a], pts[:, b], "-o", color=cmap(k / max(1, count - 1)), lw=2, ms=3,
                    label=f"step {idx[k]}" if (a, b) == views[0] else None)
        ax.plot(tip_path[:, a], tip_path[:, b], "r--", lw=1, label="end-effector path" if (a, b) == views[0] else None)
        for k, obs in enumerate(obstacles):
            if tracks is not None and np.ptp(tracks[:, k], axis=0).max() > 0:
                first = (a, b) == views[0] and k == 0
                ax.plot(tracks[:, k, a], tracks[:, k, b], ":", color="0.4", lw=1.2,
                        label="obstacle track" if first else None)
                # the obstacle where it was at each snapshot (tracks spans q: the same fraction of the way)
                ti = np.round(idx * (len(tracks) - 1) / max(1, len(q) - 1)).astype(int)
                ax.scatter(tracks[ti, k, a], tracks[ti, k, b], c=[cmap(i / max(1, count - 1)) for i in range(count)],
                           s=18, edgecolors="k", linewidths=0.5, zorder=3,
                           label="obstacle at each snapshot" if first else None)
                _draw_obstacle_2d(ax, Obstacle(obs.shape, tracks[0, k], obs.rotation, obs.radius, obs.length,
                                               obs.size), (a, b), alpha_scale=0.35)
                obs = Obstacle(obs.shape, tracks[-1, k], obs.rotation, obs.radius, obs.length, obs.size)
            _draw_obstacle_2d(ax, obs, (a, b))
        ax.set_xlabel(labels[a])
        ax.set_ylabel(labels[b])
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, loc="best")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def tip_path(robot: Robot, q: np.ndarray) -> np.ndarray:
    """End-effector positions (rows) of the configurations ``q`` (rows)."""
    return np.array([robot.tip_pose(qi).translation for qi in q])


def plot_acceleration(path: Path, q: np.ndarray, periods: list[dict], smooth: dict, title: str) -> None:
    """Peak joint acceleration and jerk per step (max |.| over joints, rad/step², rad/step³; log scale), the self
    motion shaded, each switch marked (on: green, off: red) and the peak away from the switches as a line.

    Args:
        path: the PNG.
        q: (T+1, n) executed configurations.
        periods: the self-motion periods.
        smooth: ``smoothness`` of the run (its ``switches`` and ``away_max_acceleration``).
        title: the plot's title.
    """
    v = np.diff(np.asarray(q, dtype=float), axis=0)
    a = np.abs(np.diff(v, axis=0)).max(axis=1) if len(v) > 1 else np.zeros(0)
    j = np.abs(np.diff(v, n=2, axis=0)).max(axis=1) if len(v) > 2 else np.zeros(0)
    fig, ax = plt.subplots(figsize=(8, 4))
    floor = 1e-12  # log scale: a constant-velocity stretch has zero acceleration
    ax.plot(np.arange(len(a)), np.maximum(a, floor), lw=1.0, label="acceleration")
    ax.plot(np.arange(len(j)), np.maximum(j, floor), lw=0.7, alpha=0.6, label="jerk")
    _shade_self_motion(ax, periods)
    for s in smooth.get("switches", []):
        ax.axvline(s["step"], color="tab:green" if s["kind"] == "on" else "tab:red", lw=0.6, alpha=0.7)
    away = smooth.get("away_max_acceleration") or 0.0
    if away > 0:
        ax.axhline(away, color="k", ls=":", lw=1.0, label="peak away from switches")
    ax.set_yscale("log")
    if len(a):
        ax.set_ylim(max(floor, float(a[a > 0].min()) / 2 if (a > 0).any() else floor), float(max(a.max(), 1e-11)) * 2)
    ax.set_xlabel("step")
    ax.set_ylabel("max |joint acceleration| per step²")
    ax.set_title(f"{title}: {len(smooth.get('switches', []))} switches (green on, red off)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
