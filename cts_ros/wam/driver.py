"""The WAM driver core: the PC-side joint control loop over the puck protocol, and its diagnostics. No ROS.

One :class:`WamDriver` owns a python-can bus. :meth:`WamDriver.configure` finds, wakes and reads the pucks
(libbarrett's sequence, §3.2 of the WAM CAN fact sheet, barrett-wam-can.md; :mod:`cts_ros.wam.startup`);
:meth:`WamDriver.tick` runs one control cycle (§9): request positions on group 4, collect the replies by a
deadline from the protocol's bus timing (:mod:`cts_ros.wam.timing`), estimate velocity
(:mod:`cts_ros.wam.feedback`), PID + gravity (:mod:`cts_ros.wam.pid`) towards the last accepted command
(:mod:`cts_ros.wam.commands`), and send the two packed torque frames. A tick
can also be split into :meth:`begin_tick` / :meth:`end_tick` so that tests can step the driver and the simulated
arm in lockstep.

The bus is any python-can bus: a real one (socketcan), or the simulated WAM (``sim``, :mod:`cts_ros.wam.bus`),
driven the same way. ``clock`` and ``sleep`` are the driver's time: the wall clock on a real arm, the
simulation's clock (:mod:`cts_ros.wam.simtime`) on a simulated one. With a simulated clock on a real bus (vcan and
``fake_wam``), ``reply_wall_wait`` bounds in wall time how long a tick waits for replies that are due in
simulated time.

Safety rules (issue 4): the driver never activates the arm (only the pendant does); commands are checked
before use; a fault zeroes the torque, idles the pucks and stays latched until :meth:`stop`/:meth:`start`.
"""

from __future__ import annotations

import logging
import math
import threading
from operator import gt as _gt
import time
from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np

from . import arm
from . import protocol as pr
from . import timing
from .commands import Commands
from .config import DriverConfig, joint_array
from .diagnostics import DriverDiagnostics
from .feedback import Feedback
from .gravity import CalibratedGravity
from .pid import JointPid
from .startup import PuckInfo, Startup

log = logging.getLogger(__name__)

_CAN_ERRORS: Optional[tuple] = None


def _can_errors() -> tuple:
    """(can.CanError, OSError), imported once (python-can is only needed once a bus exists)."""
    global _CAN_ERRORS
    if _CAN_ERRORS is None:
        import can

        _CAN_ERRORS = (can.CanError, OSError)
    return _CAN_ERRORS


COST_SAMPLE = 8      # tick(): its CPU time is read on one tick in this many


@dataclass
class TickResult:
    """What one control cycle measured and did."""

    fresh: bool                       # all 7 positions arrived this tick and the driver is healthy
    q: np.ndarray
    v: np.ndarray
    effort: np.ndarray                # joint torque actually sent (from the clamped puck units)
    sent_torque: bool
    compute_time: float = 0.0         # CPU time of this tick's own work [s]


class WamDriver(Startup, Commands, Feedback, DriverDiagnostics):
    """The driver core over a python-can bus. Thread-safe for set_command/hold against tick.

    Args:
        bus: a python-can bus (socketcan, virtual, or the simulated WAM ``sim``).
        config: the parameters (validated here); None: the defaults.
        model: a pinocchio model of the arm, for gravity compensation; None: no gravity torque.
        clock: the driver's time [s] (a simulated arm: the simulation's clock).
        sleep: a wait on that clock (start-up's pauses).
        reply_wall_wait: None: replies are waited for until the deadline on ``clock`` (the wall clock, or a
            simulation whose replies are due at once). A number: the clock is simulated and stands still within
            a tick; a reply may be late in wall time (another process on a slow host) and still on time in
            simulated time, so the tick waits up to this many wall seconds for it.

    Raises:
        ConfigError: (a ValueError) a bad parameter in ``config``.
    """

    def __init__(self, bus, config: Optional[DriverConfig] = None, model=None,
                 clock: Callable[[], float] = time.monotonic, sleep: Callable[[float], None] = time.sleep,
                 reply_wall_wait: Optional[float] = None):
        self.bus = bus
        self.reply_wall_wait = reply_wall_wait
        self.cfg = config or DriverConfig()
        self.cfg.validate()
        # per-joint limits as arrays once, not on every tick
        self._c = {k: joint_array(getattr(self.cfg, k)) for k in ("velocity_limits", "joint_lower", "joint_upper")}
        self.pid = JointPid(self.cfg)
        self._no_gravity = [0.0] * arm.DOF
        self._vlim_factor: Optional[float] = None
        self._vlim: list = []
        self.clock = clock
        self.sleep = sleep
        self.model = model
        self._pin = None
        self._pdata = None
        if model is not None:
            import pinocchio as pin

            self._pin = pin
            self._pdata = model.createData()
        self.pucks = {i: PuckInfo(i) for i in self.cfg.puck_ids}
        # §1.5: the CAN ID of each puck's packed position reply -> that puck (the per-frame fast path)
        self._position_ids = {pr.position_reply_id(i): p for i, p in self.pucks.items()
                              if pr.MIN_NODE_ID <= i <= pr.MAX_NODE_ID}
        self._calgrav = CalibratedGravity(self.cfg.gravity_mus) if len(self.cfg.gravity_mus) else None
        # the tick's wait for the position replies (set at configure from the protocol's timing, §9)
        self.reply_deadline_s, self.reply_deadline_note = timing.reply_deadline(self.cfg.period, 3,
                                                                                self.cfg.reply_margin)
        self.position_dlc = 3
        self.poles7: Optional[int] = None
        self.safety_limits_reset = False
        self.safety_ifault_sent = False
        self.resent_torques = 0        # ticks that sent the last torque again (a count more than a tick old)
        self.extrapolated = 0          # ticks whose torque used a count one tick old, moved on by its rate
        self.idled_uncontrolled = 0    # pucks found in TORQUE while the driver did not control them: idled
        self._prev_sample: Optional[float] = None   # the last tick's sample time (a late reply's own)
        self._late: dict[int, int] = {}          # puck -> the count of its late reply to the last request
        self._late_window = False                # _on_frame: reading what came before this tick's request
        self._preq_key: Optional[tuple] = None
        self._preq: Optional[pr.Frame] = None
        self._get_requests: dict = {}
        self._max_missed = 0
        self.safety = PuckInfo(self.cfg.safety_id)
        self.tr: Optional[arm.Transmission] = None
        self.lock = threading.RLock()
        self.configured = False
        self.running = False
        self.fault: Optional[str] = None
        self.bus_state = "closed"
        self.safety_mode: Optional[int] = None
        self.safety_zero: Optional[int] = None
        self.puck_mode: Optional[int] = None
        self.tl2: Optional[int] = None
        self.vl2: Optional[int] = None
        self.p_prop = 48
        self.t_prop = 42
        self._reset_state()
        self.rejected = 0
        self.last_reject: Optional[str] = None
        self.ignored_while_held = 0  # joint commands refused because ~/hold is latched (also in rejected)
        self.overspeed_warnings = 0  # listen_only: ticks with a joint over its velocity fault limit
        self.last_overspeed = ""
        self._overspeed_logged: Optional[float] = None
        self.ticks = 0
        self._t_sample = 0.0           # tick(): when this tick's position request went out
        self.frames_sent = 0
        self.unexpected = 0
        self.tick_times: list = []   # CPU seconds per tick (thread time; tick(): one in COST_SAMPLE), diagnostics
        self._n_tick = 0
        self._cpu = 0.0

    # ------------------------------------------------------------------ bus helpers

    def _send(self, frame: pr.Frame) -> None:
        """Send one frame."""
        try:
            self.bus.send(pr.to_message(frame), 0.01)     # timeout, positional: any python-can bus takes it so
        except _can_errors() as e:
            self.bus_state = f"send error: {e}"
            raise
        self.frames_sent += 1

    # ------------------------------------------------------------------ lifecycle

    def _reset_state(self) -> None:
        self.q = np.zeros(arm.DOF)
        self.v = np.zeros(arm.DOF)
        self.target = None
        self.pid.reset()
        self.last_cmd_time: Optional[float] = None
        self.watchdog_tripped = False
        self.last_now: Optional[float] = None
        self.effort = np.zeros(arm.DOF)
        self._got: dict[int, int] = {}
        self._rebase = False
        self.active = False
        self.held = False      # ~/hold latched: commands are refused until release() (or stop/start)
        self._last_units: Optional[list] = None    # the torque (puck units) last sent by the control law

    def start(self, now: Optional[float] = None) -> None:
        """Begin control (lifecycle activate): hold where the arm is; a latched fault is cleared here only.

        Args:
            now: unused (the driver's clock gives every later time); kept for stepped callers.

        Raises:
            RuntimeError: :meth:`configure` has not succeeded.
        """
        if not self.configured:
            raise RuntimeError("configure() first")
        with self.lock:
            q, v = self.q.copy(), self.v.copy()
            self._reset_state()
            self.q, self.v = q, v
            self.target = q.copy()
            self.pid.hold(q)
            self.fault = None
            for p in self.pucks.values():
                p.missed = 0
            self.running = True
            self.ticks = 0

    def stop(self) -> None:
        """End control (lifecycle deactivate): zero torque and idle the pucks."""
        with self.lock:
            was = self.running
            self.running = False
            self.held = False
            if was and not self.cfg.listen_only and self.fault is None:
                self._safe_off()

    def _safe_off(self) -> None:
        try:
            self._send_torques(np.zeros(arm.DOF, dtype=int))
            self._set(self.cfg.position_group, self.pucks[1].table.number("MODE"), pr.MODE_IDLE, group=True)
            self.puck_mode = pr.MODE_IDLE      # as just set: the loop's status reads of it stop with a fault
        except Exception as e:  # noqa: BLE001 - the bus may be the thing that failed
            log.error("could not idle the WAM: %s", e)
        self.active = False

    def trip(self, reason: str) -> None:
        """Latch a fault from outside the tick (e.g. the node's loop caught an unexpected exception).

        Args:
            reason: the fault, one line (diagnostics' ``fault``); a fault already latched is kept.
        """
        with self.lock:
            self._trip(reason)

    def _trip(self, reason: str) -> None:
        """Latch a fault: zero torque, pucks idle, no fresh joint states until stop()/start()."""
        if self.fault is not None:
            return
        self.fault = reason
        log.error("WAM driver fault: %s", reason)
        if not self.cfg.listen_only:
            self._safe_off()
        self.active = False                 # no torque from here on (diagnostics arm_active had stayed true)
        self.effort = np.zeros(arm.DOF)

    # ------------------------------------------------------------------ the cycle

    def tick(self, now: Optional[float] = None) -> TickResult:
        """One full cycle in real time: request, wait for the replies up to the deadline, control, send.

        Without ``now`` (the node's loop) the tick's time is the clock read just before the position request
        goes out, the instant the pucks sample their encoders. A time read earlier, then a thread preempted
        before the send, would stamp a late sample early and inflate the velocity estimate (a false
        over-velocity fault). Given ``now``, that time is used throughout (stepped use).

        Args:
            now: the tick's time on the driver's clock; None: read as the request goes out (live use).

        Returns:
            What the tick measured and sent; ``compute_time`` is measured on one tick in COST_SAMPLE (nan on the
            others).
        """
        live = now is None
        now = self.clock() if live else now
        # begin_tick + collect + end_tick, with one CPU-time reading around the three (not one per phase), on one
        # tick in COST_SAMPLE: reading a thread's CPU clock is a system call (~30 us on some VMs, a tenth of a tick)
        self._n_tick += 1
        timed = self._n_tick % COST_SAMPLE == 0
        c0 = time.thread_time() if timed else 0.0
        self._cpu = 0.0
        self._got = {}
        self._t_sample = now
        self._begin(True, live)
        now = self._t_sample
        self._collect_loop(now + self.reply_deadline_s)
        r = self._end(now)
        if not timed:
            r.compute_time = math.nan
            return r
        return self._finish(r, time.thread_time() - c0)

    def begin_tick(self, now: float, poll: bool = True) -> None:
        """Send the position request (and, every few ticks, one status read): the first third of a split tick.

        Args:
            now: the tick's time (the same one is given to :meth:`end_tick`).
            poll: send the status reads (safety module MODE, puck 1 MODE) every ``status_poll_ticks``.
        """
        c0 = time.thread_time()
        self._cpu = 0.0
        self._got = {}
        try:
            self._begin(poll)
        finally:
            self._cpu += time.thread_time() - c0

    def _begin(self, poll: bool, live: bool = False) -> None:
        # replies that came after the last tick's deadline, before this request: late (counted; used as of the
        # request they answer)
        self._take_late()
        key = (self.p_prop, self.cfg.position_group)
        if key != self._preq_key:
            self._preq, self._preq_key = pr.position_request(*key), key
        # the request and the occasional status read go out back to back. The requests go on after a fault and
        # while the driver is configured but not running: they are the safety module's heartbeat (§7.1), and
        # libbarrett polls positions every cycle from the moment the arm object exists until the program ends
        if live:
            self._t_sample = self.clock()
        if not self._try_send(self._preq):
            return
        every = self.cfg.status_poll_ticks
        if poll and every > 0:
            if not self._controlling():
                every = 1        # no torque traffic: read the modes every tick, to see a Shift+Activate at once
            if self.ticks % every == 0:
                node = self.safety if (self.ticks // every) % 2 == 0 else self.pucks[1]
                if not self._try_send(self._get_request(node.node_id, node.table.number("MODE"))):
                    return
        self.ticks += 1

    def _controlling(self) -> bool:
        """The loop sends torques: running, not faulted, not listen_only."""
        return self.running and self.fault is None and not self.cfg.listen_only

    def _get_request(self, node_id: int, prop: int) -> pr.Frame:
        """pr.get_request(node_id, prop), built once per (node, property): the loop's status reads."""
        f = self._get_requests.get((node_id, prop))
        if f is None:
            f = self._get_requests[(node_id, prop)] = pr.get_request(node_id, prop)
        return f

    def _try_send(self, frame: pr.Frame) -> bool:
        try:
            self._send(frame)
            return True
        except Exception as e:  # noqa: BLE001
            self._trip(f"CAN send error: {e}")
            return False

    def _all_in(self) -> bool:
        return len(self._got) == len(self.pucks)

    def collect(self, deadline: Optional[float] = None) -> None:
        """Read frames until every position reply is in or the deadline passes: the middle of a split tick.

        Args:
            deadline: on the driver's clock; None: take only what is already queued, never wait.
        """
        c0 = time.thread_time()    # CPU time only: a blocking recv costs nothing here
        try:
            self._collect_loop(deadline)
        finally:
            self._cpu = getattr(self, "_cpu", 0.0) + time.thread_time() - c0

    def _collect_loop(self, deadline: Optional[float]) -> None:
        recv, on_frame, got, n = self.bus.recv, self._on_frame, self._got, len(self.pucks)
        wall_end = None if self.reply_wall_wait is None or deadline is None else time.monotonic() + self.reply_wall_wait
        while True:
            if deadline is None or len(got) == n:
                remaining = 0.0        # all in (or no deadline): keep draining what is already queued, never wait
            else:
                remaining = deadline - self.clock()
                if remaining < 0.0:
                    remaining = 0.0
            try:
                msg = recv(remaining)     # the timeout
            except Exception as e:  # noqa: BLE001 - python-can's CanError family, OSError
                self.bus_state = f"receive error: {e}"
                if self.running:
                    self._trip(f"CAN receive error: {e}")
                break
            if msg is None:
                if wall_end is not None and len(got) < n and time.monotonic() < wall_end:
                    continue       # simulated time stands still: a reply late in wall time is not late
                break
            on_frame(msg)

    def end_tick(self, now: float) -> TickResult:
        """Use the replies collected so far: estimate, check, control, send (the last third of a split tick).

        Args:
            now: the tick's time, as given to :meth:`begin_tick`.

        Returns:
            What the tick measured and sent.
        """
        c0 = time.thread_time()
        r = self._end(now)
        return self._finish(r, getattr(self, "_cpu", 0.0) + time.thread_time() - c0)

    def _finish(self, r: TickResult, cpu: float) -> TickResult:
        self._cpu = 0.0
        r.compute_time = cpu
        self.tick_times.append(cpu)
        if len(self.tick_times) > 5000:
            del self.tick_times[:2500]
        return r

    def _end(self, now: float) -> TickResult:
        cfg = self.cfg
        with self.lock:
            if self.fault is not None or not self.running:
                self._update_measurement(now)    # measured on (the heartbeat's replies), never published
                self._idle_if_uncontrolled()
                return self._result(False, False)
            complete = self._update_measurement(now)
            if self._max_missed >= cfg.max_missed_ticks:
                worst = max(self.pucks.values(), key=lambda p: p.missed)
                why = f"puck {worst.node_id} missed {worst.missed} consecutive position replies"
                if all(p.missed > 0 for p in self.pucks.values()):
                    why += " (all pucks silent: E-stop or power loss?)"
                self._trip(why)
                return self._result(False, False)
            if cfg.velocity_fault_factor != self._vlim_factor:
                self._vlim_factor = cfg.velocity_fault_factor
                self._vlim = (self._c['velocity_limits'] * cfg.velocity_fault_factor).tolist()
            vlim = self._vlim
            vl = self.v.tolist()
            # the loop below finds the first joint over its limit; the check in C first (no joint, nearly always)
            for j, v in (enumerate(vl) if any(map(_gt, map(abs, vl), vlim)) else ()):
                if abs(v) > vlim[j]:            # the first joint over its limit
                    why = f"joint {j + 1} velocity {v:.2f} rad/s over {vlim[j]:.2f}"
                    if cfg.listen_only:
                        # no torque is ever sent: the arm is idle and someone moves it by hand; warn, keep reading
                        self._overspeed(why, now)
                        break
                    self._trip(why)
                    return self._result(False, False)
            if cfg.listen_only:
                return self._result(complete, False)
            if self._max_missed >= 2:
                # a count more than one tick old: no torque is computed from it; the last one goes out again, as
                # the pucks would keep applying it while libbarrett waits for a reply (up to max_missed_ticks).
                # None yet (just activated): nothing is sent, and the pucks keep what they apply
                if self._last_units is None:
                    return self._result(False, False)
                self.resent_torques += 1
                try:
                    self._send_torques(self._last_units)
                except Exception as e:  # noqa: BLE001
                    self._trip(f"CAN send error: {e}")
                    return self._result(False, False)
                return self._result(False, True)
            if self._max_missed == 1:
                self.extrapolated += 1
            try:
                units = self._control(now)
            except ValueError as e:
                # a non-finite torque (e.g. a NaN measurement reaching the PID): never let it kill the loop
                self._trip(f"control error: {e}")
                return self._result(False, False)
            try:
                self._send_torques(units)
            except Exception as e:  # noqa: BLE001
                self._trip(f"CAN send error: {e}")
                return self._result(False, False)
            return self._result(complete, True)

    def _control(self, now: float) -> list:
        """The PID's torques for this tick, as puck units; the reference follows the arm while it is idle."""
        cfg = self.cfg
        ts = self.pid.time_step(now)
        self.active = self.safety_mode == pr.SAFETY_ACTIVE and self.puck_mode in (None, pr.MODE_TORQUE)
        if not self.active:
            # pucks ignore torque in IDLE: follow the arm so that activation starts from where it is
            self.target = self.q.copy()
            self.pid.follow(self.q)
        elif self.last_cmd_time is not None and not self.watchdog_tripped and \
                now - self.last_cmd_time > cfg.command_timeout:
            # watchdog: hold the last *measured* position, never the stale command
            self.watchdog_tripped = True
            self.target = self.q.copy()
            self.pid.hold(self.q)
            log.warning("no joint command for %.2f s: holding the measured position", cfg.command_timeout)
        grav = self._no_gravity
        if cfg.gravity_compensation:
            if self._calgrav is not None:      # libbarrett's calibrated model (gravitycal.conf mus)
                grav = self._calgrav.torques(self.q.tolist())
            elif self._pin is not None:
                grav = self._pin.computeGeneralizedGravity(self.model, self._pdata, self.q).tolist()
        tau = self.pid.torques(self.q.tolist(), self.target.tolist(), grav, ts, self.pid.ref_dt)
        units = self.tr.joint_torque_to_puck_list(tau)
        self.effort = np.array(self.tr.puck_to_joint_torque_list(units))
        self._last_units = units
        return units

    def _idle_if_uncontrolled(self) -> None:
        """Pucks in TORQUE while the driver does not control them (Shift+Activate between configure and activate,
        or after a fault): the heartbeat keeps the safety module from idling them, so the driver does, as at
        configure (§3.2 step 6), rather than leave them on a torque nobody computes."""
        if self.cfg.listen_only or self.puck_mode != pr.MODE_TORQUE or not self.configured:
            return
        log.warning("pucks in TORQUE mode while the driver does not control them (%s): idled; Shift+Idle and "
                    "Shift+Activate once the driver is active", "faulted" if self.fault else "not active")
        try:
            self._set(self.cfg.position_group, self.pucks[1].table.number("MODE"), pr.MODE_IDLE, group=True)
        except Exception as e:  # noqa: BLE001
            log.error("could not idle the WAM: %s", e)
        self.puck_mode = pr.MODE_IDLE
        self.idled_uncontrolled += 1

    def _send_torques(self, units) -> None:
        pidx = [p.pidx for p in self.pucks.values()]   # (PIDX can change during configure)
        for f in pr.torque_frames([int(u) for u in units], self.t_prop, pidx, self.cfg.lower_group,
                                  self.cfg.upper_group):
            self._send(f)

    def _result(self, fresh: bool, sent: bool) -> TickResult:
        return TickResult(fresh and self.fault is None, self.q.copy(), self.v.copy(), self.effort.copy(), sent)
