"""The nodes of the full stack (controller + wam_driver [+ fake_wam] [+ obstacle_player, for a scenario whose
obstacles move]) and their parameters, as plain data.

One pure function, ``stack_nodes``, is the single source for both ``cts_demo`` (which starts the processes
itself: no ros2 launch here) and ``launch/cts_wam.launch.py`` (launch_ros Node actions for a Jazzy install), so
the two cannot drift apart.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import ConfigError

PACKAGE = "cts_ros"
# A real arm's driver runs SCHED_FIFO above the controller's loop (loop_priority 50), as libbarrett does. A
# simulated arm runs on simulated time instead: every node of the stack on the simulation's /clock, nothing
# real-time (a simulation must not take the CPU from the processes it simulates for), and a slow host only
# makes the run take longer.
DRIVER_RT_PRIORITY = 60
DRIVER_RATE_HZ = 500.0  # config/wam.yaml's rate_hz: fake_wam's tick clock must match the driver's rate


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


def stack_nodes(scenario: str | None, method: str | None = None, bus: str | None = None,
                activate_after: float = 2.0, sim: bool | None = None, listen_only: bool = False) -> list[NodeSpec]:
    """The stack's nodes and parameters. Simulation is always explicit: a bus name alone never starts a simulator.

    * ``bus`` None: a simulated stack on simulated time, the driver's in-process simulated WAM
      (``can_interface: sim``); ``sim`` must not be False.
    * ``bus`` and ``sim=True``: a simulated WAM on that SocketCAN channel (e.g. ``vcan0``): ``fake_wam`` as its own
      process, its clock the driver's position requests (``--tick-rate``), pressing its simulated Shift+Activate
      once the driver's loop has polled it for ``activate_after`` s (simulated).
    * ``bus`` and ``sim=False``: a real arm on that channel (e.g. ``can0``): the driver (``listen_only`` as given,
      SCHED_FIFO where permitted) and the controller on the wall clock, no simulator. ``scenario`` may be None
      (the controller then waits for goals on ``goal_pose``).
    * ``bus`` with ``sim`` None: refused (ConfigError, a ValueError), so that ``can0`` can never get a simulator by
      default.

    A simulated stack runs on simulated time: every node on the simulation's clock, nothing real-time (a
    simulation must not take the CPU from the processes it simulates for), and a slow host only takes longer."""
    if bus is None:
        if sim is False:
            raise ConfigError("a real arm needs its CAN bus (e.g. can0)")
        sim = True
    elif sim is None:
        raise ConfigError(f"bus {bus!r}: say whether it is a simulated arm (sim: fake_wam runs there) or a real one "
                         "(sim false: no simulator); a bus name alone never starts a simulator")
    if scenario is None and sim:
        raise ConfigError("a simulated stack runs a scenario: name one")
    ctl: dict[str, Any] = {}
    if scenario is not None:
        ctl.update({"start_task": str(scenario), "obstacle_shapes": scenario_obstacle_shapes(scenario)})
    if sim:
        ctl.update({"use_sim_time": True, "loop_priority": 0})   # every node on the simulation's clock
    if method:
        ctl["method"] = method
    # the driver first: cts_demo starts the controller once the arm is active
    nodes = []
    if bus is None:
        nodes.append(NodeSpec("wam_driver", "wam_driver", ("config/wam.yaml",),
                              {"can_interface": "sim", "sim_lockstep": True}))
    elif sim:
        # the fake arm first: the driver looks for pucks when it configures
        nodes.append(NodeSpec("fake_wam", "fake_wam", arguments=(
            "--interface", "socketcan", "--channel", bus, "--activate-when-polled", f"{activate_after:g}",
            "--tick-rate", f"{DRIVER_RATE_HZ:g}"), ros=False))
        nodes.append(NodeSpec("wam_driver", "wam_driver", ("config/wam.yaml",),
                              {"can_interface": "socketcan", "can_channel": bus, "sim_time": True,
                               "sim_lockstep": True}))
    else:
        # a real arm: the wall clock, the driver real-time as libbarrett runs its loop, never a simulator
        nodes.append(NodeSpec("wam_driver", "wam_driver", ("config/wam.yaml",),
                              {"can_interface": "socketcan", "can_channel": bus, "listen_only": bool(listen_only),
                               "loop_priority": DRIVER_RT_PRIORITY}))
    nodes.append(NodeSpec("controller", "controller", ("config/controller.yaml",), ctl))
    if scenario is not None and scenario_moves(scenario):
        # moving obstacles (issue 12): their poses from a process of their own at a tracker's rate, on the
        # stack's clock, the scenario's time the controller's task time
        player: dict[str, Any] = {"scenario": str(scenario), "time_origin": "task"}
        if sim:
            player["use_sim_time"] = True
        nodes.append(NodeSpec("obstacle_player", "obstacle_player", (), player))
    return nodes


def scenario_moves(scenario: str) -> bool:
    """Whether any of the scenario's obstacles moves (its ``motion``)."""
    from .core.scenario import load_scenario

    return load_scenario(scenario).world() is not None


def launch_actions(specs: list[NodeSpec], share: Path) -> list:
    """launch_ros ``Node`` actions for the specs (a Jazzy install's launch files): later parameter entries win,
    the shipped YAML files first, then the stack's overrides, as cts_demo's params file does; a plain program
    (fake_wam: argparse, no --ros-args) gets its arguments only."""
    from launch_ros.actions import Node

    out = []
    for spec in specs:
        if spec.ros:
            out.append(Node(package=PACKAGE, executable=spec.executable, name=spec.name, output="screen",
                            arguments=list(spec.arguments),
                            parameters=[*(str(p) for p in spec.params_paths(share)), dict(spec.parameters)]))
        else:
            out.append(Node(package=PACKAGE, executable=spec.executable, output="screen",
                            arguments=list(spec.arguments)))
    return out


def apply_sets(specs: list[NodeSpec], sets: list[str]) -> list[NodeSpec]:
    """``NODE.NAME=VALUE`` overrides (e.g. a slow or emulated host: ``wam_driver.rate_hz=50``): VALUE is YAML; a ROS
    node gets it as a parameter (after its files and the stack's own overrides), a plain program (fake_wam) as
    ``--name-with-dashes VALUE``. Raises ConfigError (a ValueError) naming the bad entry."""
    import dataclasses

    import yaml

    by_name = {s.name: s for s in specs}
    for item in sets:
        key, sep, raw = item.partition("=")
        node, dot, name = key.strip().partition(".")
        if not sep or not dot or not name:
            raise ConfigError(f"--set {item!r}: want NODE.NAME=VALUE")
        if node not in by_name:
            raise ConfigError(f"--set {item!r}: no node '{node}' in this stack (one of {', '.join(by_name)})")
        spec = by_name[node]
        if spec.ros:
            try:
                value = yaml.safe_load(raw) if raw.strip() else ""
            except yaml.YAMLError as exc:
                raise ConfigError(f"--set {item!r}: bad YAML value: {exc}") from None
            spec = dataclasses.replace(spec, parameters={**spec.parameters, name: value})
        else:
            spec = dataclasses.replace(spec, arguments=(*spec.arguments, "--" + name.replace("_", "-"), raw))
        by_name[node] = spec
    ctl, drv = by_name.get("controller"), by_name.get("wam_driver")
    if ctl is not None and drv is not None:
        rates = {n.name: n.parameters.get("rate_hz", DRIVER_RATE_HZ) for n in (ctl, drv)}
        try:
            same = float(rates["controller"]) == float(rates["wam_driver"])
        except (TypeError, ValueError):
            same = True   # not a number: the node itself refuses it, with its reason
        if not same:
            # lockstep: the driver's clock waits for one command per tick, so both must tick at the same rate
            raise ConfigError(f"--set: controller.rate_hz ({rates['controller']}) and wam_driver.rate_hz "
                             f"({rates['wam_driver']}) must be equal (the stack runs in lockstep); set both")
    fake = by_name.get("fake_wam")
    if fake is not None and drv is not None and "rate_hz" in drv.parameters and "--tick-rate" in fake.arguments:
        # fake_wam's clock moves one driver period per position request: it follows the driver's rate
        args = list(fake.arguments)
        args[args.index("--tick-rate") + 1] = f"{float(drv.parameters['rate_hz']):g}"
        by_name["fake_wam"] = dataclasses.replace(fake, arguments=tuple(args))
    return [by_name[s.name] for s in specs]


def without_realtime(specs: list[NodeSpec]) -> list[NodeSpec]:
    """Every process on normal scheduling: ``loop_priority: 0`` for the controller and the driver. For
    a machine too slow for real-time threads (an emulated VM: a busy SCHED_FIFO driver there starves fake_wam)."""
    import dataclasses

    out = []
    for s in specs:
        if s.name in ("controller", "wam_driver"):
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
