"""The nodes of the full stack (controller + wam_driver [+ fake_wam]) and their parameters, as plain data.

One pure function, ``stack_nodes``, is the single source for both ``cts_demo`` (which starts the processes
itself: no ros2 launch here) and ``launch/cts_wam.launch.py`` (launch_ros Node actions for a Jazzy install), so
the two cannot drift apart.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

PACKAGE = "cts_ros"
# The driver's 500 Hz loop keeps the safety module's heartbeat (100 ms) alive: above the controller's own
# SCHED_FIFO threads (loop_priority 50), so a busy machine (the decision worker, the demo's recorder) cannot
# starve it and idle the arm.
SIM_HEARTBEAT_TIMEOUT = 0.5  # s, simulate mode only
DRIVER_RT_PRIORITY = 60


@dataclass(frozen=True)
class NodeSpec:
    """One process of the stack. ``ros``: an rclpy node taking ``--ros-args`` (params files, then overrides);
    else a plain executable taking ``arguments``."""

    name: str
    executable: str
    params_files: tuple[str, ...] = ()  # paths relative to the package share directory
    parameters: dict[str, Any] = field(default_factory=dict)
    arguments: tuple[str, ...] = ()
    ros: bool = True
    rt_priority: int = 0  # SCHED_FIFO priority to start the process with where permitted (0: normal)

    def params_paths(self, share: Path) -> list[Path]:
        return [Path(share) / p for p in self.params_files]


def scenario_obstacle_shapes(scenario: str) -> list[str]:
    """The scenario's obstacles as controller ``obstacle_shapes`` entries (shape + initial pose, one YAML flow
    mapping each): the same thing the controller derives from ``start_task``, stated in the parameters."""
    import json

    from .core.scenario import load_scenario

    out = []
    for o in load_scenario(scenario).obstacles:
        d = {**o.shape_dict(), "position": [float(x) for x in o.position]}
        out.append(json.dumps(d))  # JSON is YAML flow style
    return out


def stack_nodes(scenario: str, method: str | None = None, bus: str | None = None,
                activate_after: float = 2.0) -> list[NodeSpec]:
    """The stack for a scenario (bundled name or YAML path). ``bus`` None: the driver's in-process simulated
    pucks on a python-can virtual bus; a SocketCAN channel (e.g. ``vcan0``): the driver on it and ``fake_wam``
    as its own process there, pressing its simulated Shift+Activate once the driver's control loop has polled
    it for ``activate_after`` s (pressed earlier, the heartbeat check would idle the arm before the driver runs)."""
    ctl: dict[str, Any] = {"start_task": str(scenario), "obstacle_shapes": scenario_obstacle_shapes(scenario)}
    if method:
        ctl["method"] = method
    # the driver first: cts_demo starts the controller once the arm is active
    nodes = []
    if bus is None:
        # the simulated safety module's heartbeat check runs in the driver's process: on a shared host a stall of
        # that process looks like lost position traffic, so the simulation allows 0.5 s (a real module: <= 0.1 s)
        nodes.append(NodeSpec("wam_driver", "wam_driver", ("config/wam.yaml",),
                              {"simulate": True, "sim_heartbeat_timeout": SIM_HEARTBEAT_TIMEOUT},
                              rt_priority=DRIVER_RT_PRIORITY))
    else:
        # the fake arm first: the driver looks for pucks when it configures
        nodes.insert(0, NodeSpec("fake_wam", "fake_wam", arguments=(
            "--interface", "socketcan", "--channel", bus, "--activate-when-polled", f"{activate_after:g}"), ros=False))
        nodes.append(NodeSpec("wam_driver", "wam_driver", ("config/wam.yaml",),
                              {"simulate": False, "can_interface": "socketcan", "can_channel": bus},
                              rt_priority=DRIVER_RT_PRIORITY))
    nodes.append(NodeSpec("controller", "controller", ("config/controller.yaml",), ctl))
    return nodes


def apply_sets(specs: list[NodeSpec], sets: list[str]) -> list[NodeSpec]:
    """``NODE.NAME=VALUE`` overrides (e.g. a slow or emulated host: ``wam_driver.rate_hz=50``): VALUE is YAML; a ROS
    node gets it as a parameter (after its files and the stack's own overrides), a plain program (fake_wam) as
    ``--name-with-dashes VALUE``. Raises ValueError naming the bad entry."""
    import dataclasses

    import yaml

    by_name = {s.name: s for s in specs}
    for item in sets:
        key, sep, raw = item.partition("=")
        node, dot, name = key.strip().partition(".")
        if not sep or not dot or not name:
            raise ValueError(f"--set {item!r}: want NODE.NAME=VALUE")
        if node not in by_name:
            raise ValueError(f"--set {item!r}: no node '{node}' in this stack (one of {', '.join(by_name)})")
        spec = by_name[node]
        if spec.ros:
            try:
                value = yaml.safe_load(raw) if raw.strip() else ""
            except yaml.YAMLError as exc:
                raise ValueError(f"--set {item!r}: bad YAML value: {exc}") from None
            spec = dataclasses.replace(spec, parameters={**spec.parameters, name: value})
        else:
            spec = dataclasses.replace(spec, arguments=(*spec.arguments, "--" + name.replace("_", "-"), raw))
        by_name[node] = spec
    return [by_name[s.name] for s in specs]


def without_realtime(specs: list[NodeSpec]) -> list[NodeSpec]:
    """Every process on normal scheduling: no SCHED_FIFO start for the driver, controller ``loop_priority: 0``. For
    a machine too slow for real-time threads (an emulated VM: a busy SCHED_FIFO driver there starves fake_wam)."""
    import dataclasses

    out = []
    for s in specs:
        s = dataclasses.replace(s, rt_priority=0)
        if s.name == "controller":
            s = dataclasses.replace(s, parameters={**s.parameters, "loop_priority": 0})
        out.append(s)
    return out


def params_yaml(spec: NodeSpec) -> str:
    """The overrides of one node as a ros2 params file (``/**`` so it applies whatever the node's name)."""
    import yaml

    return yaml.safe_dump({"/**": {"ros__parameters": dict(spec.parameters)}}, sort_keys=False)


def command_line(spec: NodeSpec, lib_dir: Path, share: Path, overrides_file: Path | None = None) -> list[str]:
    """What ``ros2 run cts_ros <exe> --ros-args --params-file ...`` would run: later files win, as in launch_ros
    with ``parameters=[file, dict]``."""
    cmd = [str(Path(lib_dir) / spec.executable)]
    if not spec.ros:
        return cmd + list(spec.arguments)
    cmd += list(spec.arguments) + ["--ros-args"]
    for p in spec.params_paths(share):
        cmd += ["--params-file", str(p)]
    if overrides_file is not None:
        cmd += ["--params-file", str(overrides_file)]
    return cmd
