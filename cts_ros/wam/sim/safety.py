"""The simulated WAM's safety module (node 10): the pendant, the faults, the heartbeat and the velocity check. No ROS.

:class:`SafetyModule` is the part of :class:`~cts_ros.wam.sim.wam.SimWam` that acts as Barrett's safety board
(§7): Shift+Activate / Shift+Idle and the E-stop, the FAULT that drops the arm to IDLE, the host's settings of the
module, the heartbeat on the position requests, and the Cartesian speed of the elbow and the wrist (§7.1).

§ numbers refer to the WAM CAN fact sheet (barrett-wam-can.md).
"""
from __future__ import annotations

import logging
import math
from typing import Optional

import numpy as np

from .. import arm
from .. import protocol as pr
from ..properties import STAT_READY, STAT_RESET
from ..protocol import MODE_IDLE, MODE_TORQUE, SAFETY_ACTIVE, SAFETY_ESTOP, SAFETY_IDLE
from .devices import PEN_FAULT, PEN_FIELDS, PEN_SAFE, PEN_WARNING, SimPuck, SimSafety

log = logging.getLogger(__name__)


class SafetyModule:
    """The safety module of :class:`~cts_ros.wam.sim.wam.SimWam` (a mixin: it uses the simulator's ``safety``,
    ``pucks``, ``model``, ``lock``, ``t`` and ``_violate``)."""

    def _init_safety(self) -> None:
        """The velocity check's points and the module's timers, none running."""
        self._vel_frames = [self.model.getJointId(n) for n in self.safety.spec.velocity_joints
                            if self.model.existJointName(n)]
        self._last_points: Optional[tuple] = None
        self.cartesian_speed = 0.0
        self._last_position_request: Optional[float] = None
        self._overspeed_since: Optional[float] = None
        self.estop_count = 0
        self.ignored_faults = 0      # velocity faults that IFAULT made the module skip

    # ------------------------------------------------------------------ pendant (the person at the arm)

    def activate(self) -> bool:
        """Shift+Activate: only from IDLE with no fault showing; the module then puts the pucks in TORQUE.

        Returns:
            Whether the arm is now active.
        """
        with self.lock:
            s = self.safety
            if s.mode != SAFETY_IDLE or any(f == PEN_FAULT for f in s.fields.values()):
                return False
            s.mode = SAFETY_ACTIVE
            self._last_position_request = self.t  # heartbeat counts from now
            for p in self.pucks.values():
                if p.stat == STAT_READY and p.powered:
                    p.props["MODE"] = MODE_TORQUE
            return True

    def idle(self) -> None:
        """Shift+Idle: clears faults (encoder values kept, §7.2); after an E-stop the pucks power up in STAT 0."""
        with self.lock:
            s = self.safety
            if s.mode == SAFETY_ESTOP:
                for p in self.pucks.values():
                    p.powered = True
                    self._reset_puck(p)
            s.mode = SAFETY_IDLE
            s.fields = {n: PEN_SAFE for n in PEN_FIELDS}
            self._overspeed_since = None
            self._idle_pucks()

    def estop(self) -> None:
        """E-stop: pucks 1-7 lose power and go silent; the module answers MODE = 0 (§7.2, §7.4)."""
        with self.lock:
            self.safety.mode = SAFETY_ESTOP
            self.estop_count += 1
            for p in self.pucks.values():
                p.powered = False
                p.props["MODE"] = MODE_IDLE
                p.torque_cmd = 0

    def reset_puck(self, node_id: int) -> None:
        """Fault injection: a puck reboots into monitor firmware (STAT 0, MODE IDLE).

        Args:
            node_id: the puck (1..7).
        """
        with self.lock:
            self._reset_puck(self.pucks[node_id])

    def _reset_puck(self, p: SimPuck) -> None:
        p.stat = STAT_RESET
        p.boot_done_at = None
        p.props["MODE"] = MODE_IDLE
        p.torque_cmd = 0

    def _idle_pucks(self) -> None:
        for p in self.pucks.values():
            p.props["MODE"] = MODE_IDLE

    def _fault(self, name: str, level: int = PEN_FAULT) -> None:
        """A safety check tripped: FAULT drops the arm to IDLE (pucks MODE 0, §7.4); IFAULT skips N faults."""
        s = self.safety
        if level == PEN_FAULT and name == "VELOCITY" and s.props.get("IFAULT", 0) > 0:
            # IFAULT: the next N velocity faults are ignored (LB SafetyModule::ignoreNextVelocityFault)
            s.props["IFAULT"] -= 1
            self.ignored_faults += 1
            return
        if s.fields[name] != PEN_FAULT:
            s.fields[name] = level
        if level == PEN_FAULT and s.mode == SAFETY_ACTIVE:
            s.mode = SAFETY_IDLE
            self._idle_pucks()
            log.info("safety: %s fault at t=%.3f -> IDLE", name, self.t)

    def _safety_set(self, s: SimSafety, name: str, value: int, frame: pr.Frame) -> None:
        if s.last_config_set is not None and self.t - s.last_config_set < s.spec.config_spacing - 1e-9:
            self._violate(frame, f"configuration messages to ID 10 {1e3 * (self.t - s.last_config_set):.1f} ms "
                                 f"apart, need ≥ {1e3 * s.spec.config_spacing:.0f} ms (§7.1)")
        s.last_config_set = self.t
        if name == "MODE":
            if value > s.mode or (s.mode == SAFETY_ESTOP):
                # §7.2: software cannot raise the safety mode; §7.5: do not try
                self._violate(frame, f"host asked the safety module for MODE {value} from {s.mode}: ignored")
                return
            if value == SAFETY_IDLE:
                s.mode = SAFETY_IDLE
                self._idle_pucks()
            elif value == SAFETY_ESTOP:
                self.estop()
            return
        if name == "STAT":
            if value == STAT_READY and s.stat == STAT_RESET:
                s.boot_done_at = self.t + self.params.boot_time
                self._booting = True
            return
        if name in ("SAVE", "ID", "VERS", "ROLE", "PEN"):
            return
        if name in ("DEF", "LOAD"):
            # LB resetProperty: DEF = the property's number, LOAD = the same: that property back to its EEPROM
            # value (§2.1, §3.2 step 11); the limits' EEPROM values are the spec's
            target = s.table.name(int(value))
            eeprom = {"VL1": s.spec.vl1, "VL2": s.spec.vl2, "TL1": s.spec.tl1, "TL2": s.spec.tl2}
            if name == "DEF":
                s.props["DEF"] = int(value)
            elif target in eeprom:
                if s.props.get("DEF") != int(value):
                    self._violate(frame, f"LOAD {target} without DEF = {int(value)} first (§2.1)")
                s.props[target] = eeprom[target]
            return
        s.props[name] = int(value)

    def _timers(self, now: Optional[float] = None) -> bool:
        """Boot completions, the heartbeat and the velocity escalation; True when any of them acted (the pucks'
        state may have changed)."""
        now = self.t if now is None else now
        acted = False
        if self._booting:
            self._booting = False
            for dev in self._devices:
                if dev.boot_done_at is not None:
                    if now >= dev.boot_done_at:
                        dev.boot_done_at = None
                        dev.stat = STAT_READY
                        if isinstance(dev, SimPuck):
                            dev.props["MODE"] = MODE_IDLE
                        acted = True
                    else:
                        self._booting = True
        s = self.safety
        if s.mode == SAFETY_ACTIVE and self._last_position_request is not None:
            if now - self._last_position_request > s.spec.heartbeat_timeout:
                self._fault("HEARTBEAT")
                acted = True
        if self._overspeed_since is not None and s.mode != SAFETY_ESTOP:
            if now - self._overspeed_since >= s.spec.velocity_escalation:
                log.info("safety: still over VL2 %.2f s after the fall-back -> E-STOP", s.spec.velocity_escalation)
                self.estop()
                self._overspeed_since = None
                acted = True
        return acted

    def _check_velocity(self) -> None:
        """Cartesian speed of the elbow and wrist centre from the positions just reported (§7.1)."""
        if not self._vel_frames:
            return
        # what the module overhears: counts, turned back into joint angles
        raw = self._p_raw if self._p_raw is not None else self._all_raw_counts()
        two_pi = arm.TWO_PI    # 2π · counts / CTS per element in Python floats: the same products and quotients
        q_seen = self._m2jp @ np.array([two_pi * r / c for r, c in zip(raw, self._cts_list())])
        self._pin.forwardKinematics(self.model, self.data, q_seen)
        oMi = self.data.oMi
        pts = [oMi[j].translation.tolist() for j in self._vel_frames]     # two points: plain floats
        s = self.safety
        last = self._last_points
        if last is not None:
            # ⚠ assumed: the module compares each reading with the last one it saw, and after a gap longer than its
            # heartbeat timeout takes the jump as made in one such interval, so motion while no program ran reads
            # as a burst of speed (LB low_level_wam-inl.h: "Prevent velocity faults on startup due to WAM motion
            # while no program was running" -- the reason libbarrett sends IFAULT at every connection)
            dt, hb = self.t - last[0], s.spec.heartbeat_timeout
            dt = hb if hb < dt else dt       # min(dt, heartbeat_timeout)
            if dt > 1e-6:
                if len(pts) == 2:            # the elbow and the wrist: max over the two, written out
                    d0, d1 = math.dist(pts[0], last[1][0]), math.dist(pts[1], last[1][1])
                    self.cartesian_speed = (d1 if d1 > d0 else d0) / dt
                else:
                    self.cartesian_speed = max(math.dist(p, o) for p, o in zip(pts, last[1])) / dt
        self._last_points = (self.t, pts)
        vl2 = s.props["VL2"] / arm.VL_SCALE
        vl1 = s.props["VL1"] / arm.VL_SCALE
        if s.mode == SAFETY_ESTOP:
            return
        if self.cartesian_speed > vl2:
            if s.spec.velocity_escalation <= 0:
                self._fault("VELOCITY")
                self.estop()
            elif self._overspeed_since is None:
                self._fault("VELOCITY")
                self._overspeed_since = self.t
        else:
            self._overspeed_since = None
            if self.cartesian_speed > vl1 and s.fields["VELOCITY"] == PEN_SAFE:
                s.fields["VELOCITY"] = PEN_WARNING
