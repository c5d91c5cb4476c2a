"""``cts_demo``: the whole stack on one machine: CTS controller + WAM driver + simulated WAM, end to end.

    cts_demo [wam_one_pole|wam_two_poles|SCENARIO.yaml] [--method M] [--out DIR] [--no-record] [--bus vcan0 --sim]
             [--set NODE.NAME=VALUE ...] [--no-realtime] [--timeout S] [--startup-timeout S]

Starts ``controller`` (config/controller.yaml, ``start_task`` = the scenario) and ``wam_driver`` (config/wam.yaml;
``can_interface: sim``: the simulated WAM as the driver's bus backend; with ``--bus vcan0 --sim``: SocketCAN, and
``fake_wam`` as its own process on that bus) as separate processes, resolved like ``ros2 run`` (ament index
prefix + lib/cts_ros/<exe>), with the node list and parameters of ``cts_ros.stack.stack_nodes`` (the same as
launch/cts_wam.launch.py). Every process gets ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and the demo's own
ROS_DOMAIN_ID. The arm starts at the WAM home pose; the controller first approaches the scenario's start
(``~/status`` ``phase: approach``), then runs the task.

The demo node publishes the scenario's ``obstacles``, records ``joint_states``, ``joint_commands``,
``/diagnostics``, the controller's ``~/status`` (and a rosbag2 of them, unless --no-record), waits for the
controller's ``done`` (or ``no_solution``, a fault, a child exiting, the timeout), stops every process (SIGINT,
then SIGTERM/SIGKILL after a grace period), prints a summary and writes PNG plots into DIR. Exit status 0 only if
the task succeeded without collision.

A failure names the part and the reason (``failed part:`` in the summary). A driver fault (e.g. the simulated arm
silenced through the driver's ``~/sim/silence`` service, or ``fake_wam`` killed) ends the run: the demo keeps
listening for FAULT_WATCH_S and reports whether any joint state stamped after the fault still arrived.
``--set NODE.NAME=VALUE`` overrides one parameter of one node (``fake_wam``: its option ``--name``), e.g.
``--set controller.drift_gain=0.1``. The controller takes the CTS knobs (k, self_motion_blend, ...) from the
scenario of its ``start_task``, over its parameters: the demo warns about a --set that is lost so; state such a knob
in a scenario YAML's ``cts`` block instead. The stack runs on simulated time (the simulation is the clock, every
node on its /clock, in lockstep): a slow host needs no other rate, it only takes longer; the summary gives the
real-time factor and the CPU each process spent per simulated second. A changed rate must be set on both nodes.
"""
from __future__ import annotations

import argparse
import math
import os
import random
import signal
import sys
import time
from pathlib import Path

from ..cli.common import package_dirs
from ..stack import NodeSpec, apply_sets, command_line, params_yaml, stack_nodes, without_realtime
from .analysis import analyse
from .processes import Child
from .recorder import DemoNode, write_bag
from .report import fmt_value, print_summary, write_summary
from .supervise import Outcome, PartFailed, driver_verdict_wait, supervise, wait_arm_active

GOAL_TOL = (0.01, 0.02)  # m, rad: the measured final tip against the goal (controller.yaml's goal tolerances)
ARM_ACTIVE_TIMEOUT_S = 120.0  # default --startup-timeout: fake_wam ready, then the arm active


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    """cts_demo's options (the module docstring's first paragraph is its --help description)."""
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
                    help="s for fake_wam to come up, then for the arm to become active "
                         f"(default {ARM_ACTIVE_TIMEOUT_S:g})")
    ap.add_argument("--no-realtime", action="store_true",
                    help="every process on normal scheduling (no SCHED_FIFO driver / control loop): for an emulated "
                         "or very slow machine, where a busy real-time process starves the others")
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="NODE.NAME=VALUE",
                    help="override one parameter of one node (controller, wam_driver; fake_wam: its option "
                         "--name), VALUE in YAML; repeatable (e.g. controller.drift_gain=0.1)")
    ap.add_argument("--no-plots", action="store_true")
    return ap.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    """``cts_demo``: exit status 0 only if the task succeeded without collision; 2 on bad usage."""
    args = parse_args(sys.argv[1:] if argv is None else argv)
    return run(args)


def _installed_dirs() -> tuple[Path, Path]:
    from ament_index_python.packages import PackageNotFoundError

    try:
        return package_dirs()
    except (PackageNotFoundError, OSError):  # OSError: AMENT_PREFIX_PATH is not set (nothing sourced)
        raise SystemExit("cts_demo: package cts_ros is not in the ament index: build it with colcon and "
                         "`. install/setup.bash` first") from None


def _stack_specs(args: argparse.Namespace) -> list[NodeSpec]:
    """The nodes to start, from stack_nodes with --no-realtime and --set applied; ValueError on a bad request."""
    if args.bus and not args.sim:
        # a bus name alone never starts a simulator (it could be a real arm's can0)
        raise ValueError(f"--bus {args.bus} needs --sim: cts_demo simulates the arm, and starts fake_wam on a "
                         "bus only when told so (a real arm: launch/cts_wam_real.launch.py)")
    specs = stack_nodes(args.scenario, args.method, args.bus, sim=True)
    if args.no_realtime:
        specs = without_realtime(specs)
    return apply_sets(specs, args.sets)


def run(args: argparse.Namespace) -> int:
    """The whole demo: start the stack, supervise it, stop it, analyse and report; the exit status."""
    from ..core.scenario import load_scenario
    from ..core.strategy import METHODS
    from ..errors import ScenarioError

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
    lib, share = _installed_dirs()
    try:
        specs = _stack_specs(args)
    except ValueError as exc:
        print(f"cts_demo: {exc}", file=sys.stderr)
        return 2
    for s in specs:
        if not (lib / s.executable).is_file():
            print(f"cts_demo: {lib / s.executable} not found (rebuild with colcon)", file=sys.stderr)
            return 2
    ctl_before, ctl_after = _controller_values(specs, share)
    for warning in overridden_sets(args.sets, ctl_before, ctl_after):
        print(f"cts_demo: warning: {warning}", file=sys.stderr, flush=True)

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
    demo = DemoNode(scenario)
    ex = SingleThreadedExecutor()
    ex.add_node(demo.node)
    children: list[Child] = []
    print(f"cts_demo: {scenario.name}, method {args.method or 'cts'}, "
          f"{'bus ' + args.bus + ' with fake_wam' if args.bus else 'simulated pucks in the driver'}, "
          f"ROS_DOMAIN_ID={domain}, output {out}", flush=True)
    outcome = Outcome(False, "not started")
    try:
        _start_children(ex, demo, specs, children, stop, args.startup_timeout, env, out, lib, share)
        outcome = supervise(ex, demo, children, stop, args.timeout, t0, driver_verdict_wait(specs))
        demo.cost.stop(children)
    except PartFailed as exc:
        outcome = Outcome(False, exc.why, exc.part)
    except RuntimeError as exc:
        outcome = Outcome(False, str(exc))
    finally:
        _stop_children(children)
        ex.shutdown(timeout_sec=1.0)
        demo.node.destroy_node()
        rclpy.try_shutdown()
    res = analyse(demo.rec, scenario, out, plots=not args.no_plots, blend_window=_blend_window(ctl_after))
    res.update(demo.cost.figures())
    success, why = _verdict(res, outcome, scenario.params.collision_margin)
    if not args.no_record:
        try:
            n = write_bag(demo.rec, out / "rosbag")
            print(f"cts_demo: recorded {n} messages to {out / 'rosbag'}", flush=True)
        except Exception as exc:  # noqa: BLE001 - the run's result stands without its bag
            print(f"cts_demo: rosbag not written: {type(exc).__name__}: {exc}", file=sys.stderr)
    print_summary(res, success, why, out, outcome.part)
    write_summary(out / "summary.json", res, success, why, outcome.part, args)
    return 0 if success else 1


def _start_children(ex, demo: DemoNode, specs: list[NodeSpec], children: list[Child], stop: dict,
                    startup_timeout: float, env: dict, out: Path, lib: Path, share: Path) -> None:
    """Start the stack's processes in order (appending each to ``children`` as it starts), each once the one
    before is up: fake_wam ready, the driver's arm active.

    Raises:
        PartFailed: a process did not come up.
        RuntimeError: interrupted (a signal).
    """
    for s in specs:
        over = None
        if s.ros and s.parameters:
            over = out / "logs" / f"{s.name}.params.yaml"
            over.write_text(params_yaml(s))
        cmd = command_line(s, lib, share, over)
        children.append(Child(s, cmd, env, out / "logs" / f"{s.name}.log"))
        print(f"  started {s.name} (pid {children[-1].p.pid}): {' '.join(cmd)}", flush=True)
        if s.name == "wam_driver":
            # the controller starts on an arm that is up and active: commands sent before the driver can
            # take them would let its integration run ahead of the arm
            wait_arm_active(ex, demo, children, stop, startup_timeout)
        if s.name == "fake_wam":  # the driver looks for the pucks when it configures
            end = time.monotonic() + startup_timeout
            while "fake_wam: ready" not in children[-1].log.read_text(errors="replace"):
                if not children[-1].alive() or time.monotonic() > end:
                    raise PartFailed("fake_wam", "fake_wam did not become ready:\n" + children[-1].tail())
                if stop["signal"]:
                    raise RuntimeError(f"interrupted ({stop['signal']}) while waiting for fake_wam")
                time.sleep(0.1)


def _stop_children(children: list[Child]) -> None:
    # the controller first: the driver then holds the measured position (command_timeout), then the rest
    order = sorted(children, key=lambda c: c.name != "controller")
    for c in order:
        rc_before = c.p.poll()
        how = c.stop()
        if rc_before is None:
            print(f"  stopped {c.name} ({how}, exit {c.p.returncode})", flush=True)


def _controller_values(specs: list[NodeSpec], share: Path) -> tuple[dict, dict]:
    """The controller's parameters as it will take them: (its parameters file, then the stack's and --set's
    overrides; the same after what ``start_task``'s scenario states, the controller's own order)."""
    import yaml

    from ..controller.config import apply_start_task

    ctl = next((s for s in specs if s.name == "controller"), None)
    if ctl is None:
        return {}, {}
    values: dict = {}
    for f in ctl.params_paths(share):
        try:
            doc = yaml.safe_load(f.read_text()) or {}
        except (OSError, yaml.YAMLError):
            continue
        for key in ("/**", "controller"):
            values.update((doc.get(key) or {}).get("ros__parameters") or {})
    values.update(ctl.parameters)
    after = dict(values)
    try:
        apply_start_task(after)
    except ValueError:  # the controller refuses it, with its reason; the run fails there
        pass
    return values, after


def overridden_sets(sets: list[str], before: dict, after: dict) -> list[str]:
    """The ``--set controller.NAME=VALUE`` that start_task's scenario replaces (its CTS knobs win over the
    parameters, but for a few options): each as a sentence for the user."""
    out = []
    for item in sets:
        key, _, _ = item.partition("=")
        node, _, name = key.strip().partition(".")
        if node == "controller" and name in before and after.get(name) != before[name]:
            out.append(f"--set {item}: the controller takes {name} from start_task's scenario "
                       f"({after.get(name)!r}), not from --set; state it in a scenario YAML's cts block instead")
    return out


def _blend_window(values: dict) -> int:
    """The controller's ``blend_window`` if it runs ``self_motion_blend: smooth``, else 0 (of its parameters as it
    takes them, ``_controller_values``)."""
    if values.get("self_motion_blend") != "smooth":
        return 0
    try:
        return int(values.get("blend_window", 0))
    except (TypeError, ValueError):
        return 0


def _verdict(res: dict, outcome: Outcome, collision_margin: float) -> tuple[bool, str]:
    """(success, why): the task finished, the controller reached the goal, the measured arm is there, and the
    measured clearance stayed above the collision margin."""
    clear = res.get("min_clearance", math.nan)
    collided = not (clear > collision_margin)
    arrived = (res.get("measured_final_position_error", math.inf) <= GOAL_TOL[0]
               and res.get("measured_final_orientation_error", math.inf) <= GOAL_TOL[1])
    success = outcome.ok and res.get("goal_reached", False) and arrived and not collided
    if not outcome.ok:
        why = outcome.why
    elif collided:
        why = f"collision: min clearance {fmt_value(clear, ' m')}"
    elif not res.get("goal_reached", False):
        why = res.get("final_reason", "goal not reached")
    elif not arrived:
        why = (f"the controller finished, but the measured arm is "
               f"{fmt_value(res.get('measured_final_position_error', math.nan), ' m')} from the goal")
    else:
        why = "goal reached without collision"
    return success, why


if __name__ == "__main__":
    sys.exit(main())
