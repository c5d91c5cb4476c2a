"""Watching the running stack: wait for the arm, follow the controller's ``~/status`` until the task ends or a
part fails (a child exiting, a driver fault, the arm going inactive, a lasting controller fault, the timeout),
and say which part failed and why."""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from ..cli.common import diag_float
from ..names import JOINT_COMMANDS, JOINT_STATES
from ..stack import NodeSpec
from .processes import Child
from .recorder import DemoNode

SETTLE_S = 20.0  # s to wait after `done` for the measured arm to reach the last command
SETTLE_TOL = 0.002  # rad
FAULT_WATCH_S = 2.0  # simulated s of listening after a driver fault: no joint state stamped after it may arrive
DRIVER_VERDICT_S = 10.0  # s (at least) to wait for the driver's fault after the simulated arm (fake_wam) died
# s (wall) to see the driver's watchdog hold after the controller died (command_timeout 0.3 s of simulated time,
# which starts once the driver's lockstep sees the controller's publisher gone: DDS's lease, up to ~20 s after a kill)
HOLD_CONFIRM_S = 90.0
FAULT_PERSIST_S = 3.0  # a controller `fault` (stale joint states) lasting this long ends the run


@dataclass
class Outcome:
    """How the run ended: ``ok`` (the task finished), ``why`` in words, and the part that failed."""

    ok: bool
    why: str
    part: str = ""  # which process / part failed: controller, wam_driver, fake_wam, ...


class PartFailed(RuntimeError):
    """A part of the stack failed while the demo waited for it (start-up)."""

    def __init__(self, part: str, why: str) -> None:
        super().__init__(why)
        self.part, self.why = part, why


def wait_arm_active(ex, demo: DemoNode, children: list[Child], stop: dict, timeout: float) -> None:
    """Spin until the driver reports the arm active (after the simulated Shift+Activate).

    Raises:
        PartFailed: a child exited, the driver faulted, or the arm was not active within ``timeout`` s.
        RuntimeError: interrupted (a signal).
    """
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
        js, cmds = demo.rec.raw[JOINT_STATES], demo.rec.raw[JOINT_COMMANDS]
        if not js or len(cmds) < 2:
            continue
        m = deserialize_message(js[-1][1], JointState)
        if m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec < t_done + 1.0:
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
    stamp = diag_float(d, "fault_stamp")
    if not math.isfinite(stamp):
        stamp = t_diag  # an older driver: its first FAULT diagnostics, up to 1/diagnostics_rate late
    js = demo.rec.raw[JOINT_STATES]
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
    """The driver's first FAULT diagnostics (time, key values), waiting up to ``wait`` s while the driver lives."""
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


def _child_exited(ex, demo: DemoNode, c: Child, driver: Child | None, verdict_wait: float) -> Outcome:
    """A child of the stack exited: its code and last output, and what the rest did about it (the driver holding
    after the controller, faulting after the simulated arm)."""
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
                return _child_exited(ex, demo, c, driver, verdict_wait)
        if demo.rec.drv:
            d = demo.rec.drv[-1][1]
            if d.get("state") == "FAULT":
                print(f"  [{demo.sim_now():6.1f} s] wam_driver: FAULT ({d.get('fault') or d.get('message')})",
                      flush=True)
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


