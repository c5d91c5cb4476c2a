"""A simulated Barrett WAM on a CAN bus: seven motor pucks, the safety module and the arm's dynamics.

No ROS. :class:`SimWam` is the pure core: feed it host frames with :meth:`SimWam.handle` and it returns
the replies with the time they are due; :meth:`SimWam.advance_to` integrates the arm. :class:`FakeWam`
runs a ``SimWam`` over any ``can.BusABC``, either stepped by the caller (:meth:`FakeWam.poll`, for
deterministic tests) or in its own thread (:meth:`FakeWam.start`). In-process, the simulated WAM is a bus
backend of its own (``can_interface: sim``, :class:`cts_ros.wam.bus.SimBus`).

§ numbers refer to the WAM CAN fact sheet (barrett-wam-can.md).
"""

from __future__ import annotations

import logging
import math
import operator
import random
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Callable, Iterable, Optional, Sequence

import numpy as np

from . import arm
from . import protocol as pr
from .properties import (PuckType, PropertyTable, ROLE_OPT_JOINT_ENCODER, ROLE_SAFETY, ROLE_TATER,
                         STAT_READY, STAT_RESET, table_for)

log = logging.getLogger(__name__)

# §6 puck modes, §7.2 safety modes
MODE_IDLE, MODE_DUTY, MODE_TORQUE, MODE_PID, MODE_VELOCITY, MODE_TRAPEZOIDAL = range(6)
SAFETY_ESTOP, SAFETY_IDLE, SAFETY_ACTIVE = 0, 1, 2
SAFETY_MODE_NAMES = {SAFETY_ESTOP: "ESTOP", SAFETY_IDLE: "IDLE", SAFETY_ACTIVE: "ACTIVE"}

# §7.3 PEN layout
PEN_FIELDS = ("VELOCITY", "TORQUE", "VOLTAGE", "HEARTBEAT", "OTHER")
PEN_SAFE, PEN_WARNING, PEN_FAULT = 1, 2, 4
PEN_BUTTON_NONE = 0b11
SEVEN_SEGMENT = {"0": 0x3F, "1": 0x06, "2": 0x5B, "3": 0x4F, "4": 0x66, "5": 0x6D, "6": 0x7D, "7": 0x07,
                 "A": 0x77, "E": 0x79, "H": 0x76, "L": 0x38}


def encode_pen(button: int, activate_light: bool, idle_light: bool, char: str, fields: dict) -> int:
    """Build a PEN value (§7.3): bits 27-26 button, 25/24 lights, 23-16 7-segment, 14-0 five 3-bit fields."""
    v = (button & 3) << 26 | int(activate_light) << 25 | int(idle_light) << 24 | SEVEN_SEGMENT[char] << 16
    for i, name in enumerate(PEN_FIELDS):
        v |= (fields.get(name, PEN_SAFE) & 7) << (3 * i)
    return v


def decode_pen(value: int) -> dict:
    """Inverse of :func:`encode_pen`: ``{'button':…, 'activate_light':…, 'idle_light':…, 'char':…, 'VELOCITY': 'SAFE'…}``."""
    names = {PEN_SAFE: "SAFE", PEN_WARNING: "WARNING", PEN_FAULT: "FAULT"}
    seg = (value >> 16) & 0xFF
    out = {"button": {0b11: "NONE", 0b10: "IDLE", 0b01: "ACTIVATE", 0b00: "ESTOP"}[(value >> 26) & 3],
           "activate_light": bool(value >> 25 & 1), "idle_light": bool(value >> 24 & 1),
           "char": next((c for c, s in SEVEN_SEGMENT.items() if s == seg), "?")}
    for i, name in enumerate(PEN_FIELDS):
        out[name] = names.get((value >> (3 * i)) & 7, "INVALID")
    return out


# --------------------------------------------------------------------------- configuration

@dataclass
class PuckSpec:
    """One motor puck as it would come from the factory (EEPROM values)."""

    node_id: int
    vers: int = 175
    role: int = ROLE_TATER
    cts: int = arm.DEFAULT_CTS
    ipnm: int = 2700
    grpa: int = 0
    grpb: int = 1
    grpc: int = 4
    pidx: int = 1
    mt: int = 4860
    poles: int = 12     # ⚠ only puck 7's value is meaningful to a driver (6 = wrist, 8 = gimbals, §1.3)
    sn: int = 0


def default_pucks(vers: int = 175, joint_encoders: bool = False) -> list[PuckSpec]:
    """Pucks 1-7 in the layout OWD writes (§1.4: A/B/C = 0/1/4 and 0/2/4), typical IPNM and MT (§5, §3.2)."""
    out = []
    for i in range(7):
        nid = i + 1
        role = ROLE_TATER | (ROLE_OPT_JOINT_ENCODER if joint_encoders and arm.JOINT_ENCODER_COUNTS[i] else 0)
        out.append(PuckSpec(node_id=nid, vers=vers, role=role, ipnm=int(arm.TYPICAL_IPNM[i]),
                            grpb=1 if nid <= 4 else 2, pidx=nid if nid <= 4 else nid - 4, mt=int(arm.MT[i]),
                            poles=6 if nid == 7 else 12, sn=1000 + nid))
    return out


@dataclass
class SafetySpec:
    """The safety module (node 10)."""

    vers: int = 200
    role: int = ROLE_SAFETY
    # btclient's defaults: the module overhears torque groups 1/2 and position group 3 (§1.4)
    grpa: int = 1
    grpb: int = 2
    grpc: int = 3
    vl1: int = arm.VL1_DEFAULT
    vl2: int = arm.VL2_DEFAULT
    tl1: int = arm.TL1_DEFAULT
    tl2: int = arm.TL2_DEFAULT
    zero: int = 1                       # 1 = positions already defined (§3.2 step 8)
    starts_ready: bool = True           # ⚠ whether it powers up in STAT 0 is not documented
    heartbeat_timeout: float = 0.100    # ⚠ not documented; ≤ 100 ms from OWD (§7.1)
    velocity_escalation: float = 0.5    # WIKI-SAFE: E-STOP if still over VL2 0.5 s after the fall-back to IDLE; 0 = at once
    config_spacing: float = 0.010       # WIKI-SAFE: ≥ 10 ms between configuration messages to ID 10
    # Points whose speed is checked (§7.1): the elbow and the wrist centre (wrist motion excluded)
    velocity_joints: tuple = ("wam_j4", "wam_j6")


@dataclass
class SimParams:
    """Arm dynamics and puck behaviour knobs."""

    sim_dt: float = 0.0005
    q0: Sequence[float] = tuple(arm.HOME)
    viscous: Sequence[float] = (1.0, 1.0, 0.5, 0.5, 0.05, 0.05, 0.01)         # N·m·s/rad, ⚠ assumed
    coulomb: Sequence[float] = (1.0, 1.0, 0.5, 0.5, 0.05, 0.05, 0.01)         # N·m, ⚠ assumed
    coulomb_eps: float = 0.02                                                  # rad/s, smooths sign(v)
    rotor_inertia: Sequence[float] = (1.2e-4, 1.2e-4, 1.2e-4, 1.2e-4, 1.5e-5, 1.5e-5, 1.5e-5)  # kg·m² ⚠ assumed
    idle_brake: Sequence[float] = (0.02, 0.02, 0.02, 0.02, 0.005, 0.005, 0.005)  # motor N·m·s/rad when idle ⚠
    n56: float = arm.N56_LIBBARRETT
    boot_time: float = 0.3              # STAT 0 -> 2 after a wake (libbarrett waits 1 s, §3.2 step 4)
    monitor_answers: str = "libbarrett"  # "libbarrett": the monitor table answers; "manual": only STAT and VERS (§3.1 ⚔)
    position_header: int = 0x80          # §4 advice: bit 7 = 1, bit 6 = 0
    short_dlc: int = 4                   # DLC of 16-bit property replies
    # mechanical stops at the §8.2 values, widened to take in q0 (home J4 = 3.13 rests past the 3.1 value)
    stop_margin: float = 0.0
    limit_stiffness: float = 1.0e4       # stop spring, N·m/rad (reduced per joint where the step would not be stable)
    limit_damping_ratio: float = 0.5


@dataclass
class FaultInjection:
    """Knobs to break the fake on purpose."""

    drop_fraction: float = 0.0      # fraction of motor-puck replies that are lost
    delay: float = 0.0              # extra latency of every motor-puck reply [s]
    silent: set = field(default_factory=set)   # puck IDs that never answer
    corrupt_next: int = 0           # the next N motor-puck replies are sent corrupted
    corrupted: int = 0              # how many were (a count, for reports)
    seed: int = 0


class FrameLog:
    """The (t, Frame) of every frame the host sent, oldest first, at most ``maxlen`` (the oldest drop out).

    Used like the deque it replaces (append, len, iteration, indexing and slices, clear), but stored as three
    deques of plain numbers and bytes: a long simulated run then adds no objects for Python's cyclic garbage
    collector to track and traverse (two per frame before), so its collections stay short and rare.
    """

    def __init__(self, maxlen: Optional[int] = None):
        self.maxlen = maxlen
        self._t: deque = deque(maxlen=maxlen)
        self._id: deque = deque(maxlen=maxlen)
        self._data: deque = deque(maxlen=maxlen)

    def append(self, item: tuple) -> None:
        t, frame = item
        self._t.append(t)
        self._id.append(frame.arbitration_id)
        self._data.append(frame.data)

    def clear(self) -> None:
        self._t.clear()
        self._id.clear()
        self._data.clear()

    def __len__(self) -> int:
        return len(self._t)

    def __iter__(self):
        for t, i, d in zip(self._t, self._id, self._data):
            yield t, pr.Frame(i, d)

    def __getitem__(self, k):
        if isinstance(k, slice):
            return [self[i] for i in range(*k.indices(len(self)))]
        return self._t[k], pr.Frame(self._id[k], self._data[k])

    def __repr__(self) -> str:
        return f"FrameLog({len(self)} frames, maxlen={self.maxlen})"


@dataclass
class Violation:
    t: float
    frame: pr.Frame
    reason: str

    def __str__(self) -> str:
        return f"t={self.t:.4f} {self.frame.arbitration_id:03X}#{self.frame.data.hex().upper()}: {self.reason}"


# --------------------------------------------------------------------------- devices

class _Device:
    """State common to the motor pucks and the safety module: STAT, table, groups, properties."""

    def __init__(self, node_id: int, vers: int, role: int, puck_type: PuckType, stat: int):
        self.node_id = node_id
        self.vers = vers
        self.role = role
        self.puck_type = puck_type
        self.stat = stat
        self.boot_done_at: Optional[float] = None
        self.props: dict[str, int] = {}

    @property
    def table(self) -> PropertyTable:
        return table_for(PuckType.MONITOR if self.stat == STAT_RESET else self.puck_type, self.vers)

    def groups(self) -> tuple:
        return self.props.get("GRPA", -1), self.props.get("GRPB", -1), self.props.get("GRPC", -1)

    def value(self, name: str) -> Optional[int]:
        if name == "VERS":
            return self.vers
        if name == "ROLE":
            return self.role
        if name == "STAT":
            return self.stat
        if name == "ID":
            return self.node_id
        return self.props.get(name)


class SimPuck(_Device):
    def __init__(self, spec: PuckSpec):
        super().__init__(spec.node_id, spec.vers, spec.role, PuckType.MOTOR, STAT_RESET)
        self.spec = spec
        self.props.update(SN=spec.sn, ERROR=0, ADDR=0, VALUE=0, LOCK=0, MODE=MODE_IDLE, TEMP=30, PTEMP=30,
                          OTEMP=70, GRPA=spec.grpa, GRPB=spec.grpb, GRPC=spec.grpc, T=0, MT=spec.mt, V=0,
                          MV=0, CTS=spec.cts, PIDX=spec.pidx, IPNM=spec.ipnm, POLES=spec.poles, KP=2000,
                          KD=8000, KI=0, TSTOP=0, JIDX=spec.node_id, ECMAX=0, ECMIN=0, MECH=0, VBUS=48)
        self.offset = 0          # counts = round(motor angle · CTS/2π) + offset
        self.torque_cmd = 0      # last packed torque for this puck, puck units
        self.powered = True

    @property
    def has_joint_encoder(self) -> bool:
        return bool(self.role & ROLE_OPT_JOINT_ENCODER)


class SimSafety(_Device):
    def __init__(self, spec: SafetySpec):
        super().__init__(pr.SAFETY_ID, spec.vers, spec.role, PuckType.SAFETY,
                         STAT_READY if spec.starts_ready else STAT_RESET)
        self.spec = spec
        self.props.update(SN=10, ERROR=0, ADDR=0, VALUE=0, LOCK=0, TEMP=30, VBUS=48, GRPA=spec.grpa,
                          GRPB=spec.grpb, GRPC=spec.grpc, ZERO=spec.zero, SAFE=0, VL1=spec.vl1, VL2=spec.vl2,
                          TL1=spec.tl1, TL2=spec.tl2, VOLTL1=36, VOLTL2=30, VOLTH1=54, VOLTH2=57, PWR=0,
                          MAXPWR=0, IFAULT=0, VNOM=48)
        self.mode = SAFETY_IDLE
        self.fields = {n: PEN_SAFE for n in PEN_FIELDS}
        self.last_config_set: Optional[float] = None

    def value(self, name: str) -> Optional[int]:
        if name == "MODE":
            return self.mode
        if name == "PEN":
            return self.pen()
        return super().value(name)

    def pen(self) -> int:
        char = {SAFETY_ESTOP: "E", SAFETY_IDLE: "0", SAFETY_ACTIVE: "A"}[self.mode]  # ⚠ display mapping assumed
        if self.fields["HEARTBEAT"] == PEN_FAULT:
            char = "H"
        return encode_pen(PEN_BUTTON_NONE, self.mode == SAFETY_ACTIVE, self.mode == SAFETY_IDLE, char, self.fields)


# --------------------------------------------------------------------------- the simulated arm

class SimWam:
    """Seven pucks, the safety module and the arm, stepped with explicit times (seconds, any origin)."""

    def __init__(self, model, pucks: Optional[Sequence[PuckSpec]] = None, safety: Optional[SafetySpec] = None,
                 params: Optional[SimParams] = None, faults: Optional[FaultInjection] = None, t0: float = 0.0):
        import pinocchio as pin

        self._pin = pin
        self.params = params or SimParams()
        self.faults = faults or FaultInjection()
        self._rng = random.Random(self.faults.seed)
        self.pucks = {s.node_id: SimPuck(s) for s in (pucks or default_pucks())}
        if sorted(self.pucks) != list(range(1, 8)):
            raise ValueError("the WAM needs pucks 1..7")
        self.safety = SimSafety(safety or SafetySpec())
        self._devices = [*self.pucks.values(), self.safety]   # the motor pucks, then the safety module
        self._booting = False      # some device has a boot_done_at pending (_timers looks only then)
        self._p_raw: Optional[list] = None   # raw counts while a position request is handled
        self.violations: list[Violation] = []
        self.received = FrameLog(maxlen=200000)   # (t, Frame) of every host frame, for tests
        self._targets: dict[int, list] = {}       # CAN ID -> the devices it reaches (cleared by every set)
        self._cts_key: Optional[tuple] = None
        self._rules_cache: Optional[pr.HostFrameRules] = None
        self._cts_arr = np.zeros(arm.DOF)
        self._get_verdicts: dict[tuple, Optional[str]] = {}   # a get's validation, by (ID, bytes, ext, remote)
        self.lock = threading.RLock()
        self.t = float(t0)

        # dynamics: reflected rotor inertia on the diagonal (pinocchio's armature, honoured by ABA/CRBA)
        self.model = model.copy() if hasattr(model, "copy") else model
        if self.model.nv != arm.DOF:
            raise ValueError(f"the WAM model needs 7 DOF, got {self.model.nv}")
        self.j2mp = arm.j2mp(self.params.n56)
        self._j2mpT = np.ascontiguousarray(self.j2mp.T)
        self._m2jp = np.linalg.inv(self.j2mp)
        jm = np.asarray(self.params.rotor_inertia, dtype=float)
        self.model.armature = np.diag(self.j2mp.T @ np.diag(jm) @ self.j2mp).copy()
        self.data = self.model.createData()
        self.brake = self.j2mp.T @ np.diag(np.asarray(self.params.idle_brake, float)) @ self.j2mp
        self._visc = np.asarray(self.params.viscous, float)
        self._coul = np.asarray(self.params.coulomb, float)
        self._inv_eps = 1.0 / self.params.coulomb_eps
        self._brake_m = np.asarray(self.params.idle_brake, float)
        self.q = np.asarray(self.params.q0, dtype=float).copy()
        self.v = np.zeros(arm.DOF)
        q0 = np.asarray(self.params.q0, dtype=float)
        self.lower = np.minimum(arm.JOINT_LOWER, q0) - self.params.stop_margin
        self.upper = np.maximum(arm.JOINT_UPPER, q0) + self.params.stop_margin
        # stop spring/damper per joint, kept inside the explicit integrator's stability bound (ω·dt < 1)
        m_diag = np.diag(pin.crba(self.model, self.data, q0)).copy()
        dt = self.params.sim_dt
        self.stop_k = np.minimum(self.params.limit_stiffness, 0.5 * m_diag / dt ** 2)
        self.stop_d = 2.0 * self.params.limit_damping_ratio * np.sqrt(self.stop_k * m_diag)
        # explicit damping (viscous, smoothed Coulomb, idle brake) is only stable for dt < 2·m/c per joint
        c = (np.asarray(self.params.viscous, float) + np.asarray(self.params.coulomb, float) / self.params.coulomb_eps
             + np.diag(self.brake))
        dt_max = float(np.min(2.0 * m_diag / np.maximum(c, 1e-12)))
        if dt > 0.8 * dt_max:
            raise ValueError(f"sim_dt {dt} too large for the friction/brake model (stable below {dt_max:.4f} s)")
        self.applied_joint_torque = np.zeros(arm.DOF)
        # the same per-joint constants as lists, for _step's plain-float arithmetic
        self._visc_l, self._coul_l = self._visc.tolist(), self._coul.tolist()
        self._upper_l, self._lower_l = self.upper.tolist(), self.lower.tolist()
        self._stop_k_l, self._stop_d_l = self.stop_k.tolist(), self.stop_d.tolist()
        self._vel_frames = [self.model.getJointId(n) for n in self.safety.spec.velocity_joints
                            if self.model.existJointName(n)]
        self._last_points: Optional[tuple] = None
        self.cartesian_speed = 0.0
        self._last_position_request: Optional[float] = None
        self._overspeed_since: Optional[float] = None
        self.estop_count = 0
        self.position_requests = 0
        self.torque_frames = 0

    # ------------------------------------------------------------------ pendant (the person at the arm)

    def activate(self) -> bool:
        """Shift+Activate: only from IDLE with no fault showing; the module then puts the pucks in TORQUE."""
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
        """Fault injection: a puck reboots into monitor firmware (STAT 0, MODE IDLE)."""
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
        if level == PEN_FAULT and s.props.get("IFAULT", 0) > 0:
            s.props["IFAULT"] -= 1
            return
        if s.fields[name] != PEN_FAULT:
            s.fields[name] = level
        if level == PEN_FAULT and s.mode == SAFETY_ACTIVE:
            s.mode = SAFETY_IDLE
            self._idle_pucks()
            log.info("safety: %s fault at t=%.3f -> IDLE", name, self.t)

    # ------------------------------------------------------------------ frames in

    def _violate(self, frame: pr.Frame, reason: str) -> None:
        self.violations.append(Violation(self.t, frame, reason))
        log.debug("protocol violation: %s", self.violations[-1])

    def handle(self, frame: pr.Frame, t: Optional[float] = None, is_extended: bool = False,
               is_remote: bool = False) -> list[tuple[float, pr.Frame]]:
        """Process one frame the host sent at time t; returns ``[(due_time, reply_frame), …]``."""
        with self.lock:
            if t is not None:
                self.advance_to(t)
            self.received.append((self.t, frame))
            # shape errors: the frame is dropped; limit errors (torque over TL2): logged, and still delivered,
            # because the real pucks and safety module would act on it. A get is the same bytes every tick (the
            # position request): its verdict is kept
            data, arb = frame.data, frame.arbitration_id
            key = (arb, data, is_extended, is_remote)
            if len(data) == 1 and key in self._get_verdicts:
                reason = self._get_verdicts[key]
            else:
                reason = pr.validate_host_frame(arb, data, self._rules(), is_extended=is_extended, is_remote=is_remote)
                if len(data) == 1:
                    self._get_verdicts[key] = reason
            if reason:
                shape = pr.validate_host_frame(arb, data, pr.HostFrameRules(torque_limit=None),
                                               is_extended=is_extended, is_remote=is_remote)
                self._violate(frame, shape or reason)
                if shape:
                    return []
            cid = pr.parse_id(arb)
            out: list[tuple[float, pr.Frame]] = []
            targets = self._targets.get(arb)
            if targets is None:
                targets = []
                for dev in self._devices:
                    if cid.group:
                        # group 0 is the whole bus except the safety puck (§1.4)
                        if (cid.dst in dev.groups() and not (cid.dst == pr.GROUP_ALL and dev is self.safety)):
                            targets.append(dev)
                    elif cid.dst == dev.node_id:
                        targets.append(dev)
                self._targets[arb] = targets
            if len(data) in (4, 6):
                self._targets.clear()      # a set may change a device's groups (GRPA/B/C): look again next time
            if len(frame.data) == 8:
                self._packed_torque(frame, targets)
                return []
            p_get = len(frame.data) == 1 and self._is_p_get(frame, cid)
            if p_get:
                self._note_position_request()
                # every puck's reading at this instant, once for the replies and the safety module's check
                self._p_raw = self._all_raw_counts()
            try:
                for dev in targets:
                    if p_get and type(dev) is SimPuck and dev.powered and dev.boot_done_at is None and \
                            dev.stat == STAT_READY and dev.table.get("P") == data[0]:
                        out.append((self.t, self._position_reply(dev)))   # _device_frame's answer, directly
                    else:
                        out.extend(self._device_frame(dev, frame, cid))
                if p_get:
                    self._check_velocity()
            finally:
                self._p_raw = None
            return self._apply_reply_faults(out)

    def _rules(self) -> pr.HostFrameRules:
        # the host's torques must stay within the safety module's TL2 (§7.1): above it the arm faults
        limit = min(pr.MAX_PUCK_TORQUE, self.safety.props["TL2"])
        if self._rules_cache is None or self._rules_cache.torque_limit != limit:
            self._rules_cache = pr.HostFrameRules(t_prop=None, torque_limit=limit)
        return self._rules_cache

    def _is_p_get(self, frame: pr.Frame, cid: pr.CanId) -> bool:
        p1 = self.pucks[1]
        return p1.stat == STAT_READY and frame.data[0] == p1.table.get("P") and (
            (cid.group and cid.dst in p1.groups()) or (not cid.group and 1 <= cid.dst <= 7))

    def _device_frame(self, dev: _Device, frame: pr.Frame, cid: pr.CanId) -> list[tuple[float, pr.Frame]]:
        if isinstance(dev, SimPuck) and not dev.powered:
            return []
        if dev.boot_done_at is not None:       # still booting after a wake: deaf and mute
            return []
        table = dev.table
        data = frame.data
        if len(data) == 1:
            prop = data[0]
            name = table.name(prop)
            if dev.stat == STAT_RESET and self.params.monitor_answers == "manual" and name not in ("STAT", "VERS"):
                return []
            if name is None:
                if not cid.group:   # a group get can reach a puck that reset on its own: not the host's fault
                    self._violate(frame, f"get of property {prop}, which node {dev.node_id} "
                                         f"({table.puck_type.value}, VERS {dev.vers}) does not have")
                return []
            if isinstance(dev, SimPuck) and name == "P":
                return [(self.t, self._position_reply(dev))]
            val = dev.value(name)
            if val is None:
                return []
            dlc = 6 if table.is_wide(name) else self.params.short_dlc
            if dlc == 4 and not -(1 << 15) <= val < (1 << 16):
                dlc = 6
            return [(self.t, pr.property_reply(dev.node_id, prop, val, dlc))]
        prop, value = pr.decode_property_value(data)
        name = table.name(prop)
        if name is None:
            self._violate(frame, f"set of property {prop}, which node {dev.node_id} "
                                 f"({table.puck_type.value}, VERS {dev.vers}) does not have")
            return []
        if isinstance(dev, SimSafety):
            self._safety_set(dev, name, value, frame)
        else:
            self._puck_set(dev, name, value, frame, cid)
        return []

    def _puck_set(self, p: SimPuck, name: str, value: int, frame: pr.Frame, cid: pr.CanId) -> None:
        if name == "STAT":
            if value == STAT_READY and p.stat == STAT_RESET:
                p.boot_done_at = self.t + self.params.boot_time   # wake (§3.1); silent while it boots
                self._booting = True
            elif value == STAT_RESET:
                self._reset_puck(p)
            return
        if name == "MODE":
            if value == MODE_TORQUE:
                # §6: only the safety module puts the pucks in TORQUE; a host that does so bypasses it
                self._violate(frame, f"host set MODE=2 (TORQUE) on node {cid.dst}: only the safety module may")
            elif value not in (MODE_IDLE,) and p.node_id <= 7:
                self._violate(frame, f"host set MODE={value} on a WAM puck: puck-side control is not used (§6)")
            p.props["MODE"] = value
            return
        if name == "P":      # definePosition (§3.2 step 8)
            p.offset = int(value) - int(self._raw_counts(p))
            return
        if name == "T":
            p.torque_cmd = int(value)
            return
        if name in ("SAVE", "LOAD", "DEF", "ID", "VERS", "ROLE"):
            return        # EEPROM operations / read-only: no effect in the fake
        p.props[name] = int(value)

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
        if name in ("SAVE", "DEF", "ID", "VERS", "ROLE", "PEN"):
            return
        if name == "LOAD":
            sp = s.spec   # DEF+LOAD restores the EEPROM defaults (§3.2 step 11)
            s.props.update(VL1=sp.vl1, VL2=sp.vl2, TL1=sp.tl1, TL2=sp.tl2)
            return
        s.props[name] = int(value)

    def _packed_torque(self, frame: pr.Frame, targets: Iterable[_Device]) -> None:
        t_prop, vals = pr.decode_packed_torques(frame.data)
        self.torque_frames += 1
        for dev in targets:
            if isinstance(dev, SimSafety):
                # §7.1: the module checks the commanded torques against TL1 (warning) and TL2 (fault)
                worst = max(abs(v) for v in vals)
                if worst > dev.props["TL2"]:
                    self._fault("TORQUE")
                elif worst > dev.props["TL1"] and dev.fields["TORQUE"] == PEN_SAFE:
                    dev.fields["TORQUE"] = PEN_WARNING
                continue
            assert isinstance(dev, SimPuck)
            if not dev.powered or dev.stat != STAT_READY or dev.boot_done_at is not None:
                continue
            if t_prop != dev.table.get("T"):
                self._violate(frame, f"packed torque header {frame.data[0]:#04x} does not name T of puck {dev.node_id}")
                continue
            slot = dev.props.get("PIDX", 0)
            if 1 <= slot <= 4:
                dev.torque_cmd = vals[slot - 1]

    def _note_position_request(self) -> None:
        self._last_position_request = self.t
        self.position_requests += 1

    # ------------------------------------------------------------------ frames out

    def _all_raw_counts(self) -> list[int]:
        """Each puck's motor encoder count now, before its offset: round(motor angle · CTS / 2π)."""
        motor = self.j2mp @ self.q
        return np.rint(motor * self._cts() / arm.TWO_PI).astype(int).tolist()

    def _raw_counts(self, p: SimPuck) -> int:
        raw = self._p_raw if self._p_raw is not None else self._all_raw_counts()
        return raw[p.node_id - 1]

    def counts(self) -> np.ndarray:
        """What each puck's P currently reads (before the 22-bit packing)."""
        return np.array([self._raw_counts(p) + p.offset for p in self.pucks.values()])

    def _position_reply(self, p: SimPuck) -> pr.Frame:
        sec = None
        if p.has_joint_encoder:
            jc = arm.JOINT_ENCODER_COUNTS[p.node_id - 1]
            sec = int(round(self.q[p.node_id - 1] * jc / arm.TWO_PI)) if jc else 0
        return pr.position_reply(p.node_id, self._raw_counts(p) + p.offset, sec, self.params.position_header)

    def _apply_reply_faults(self, out: list[tuple[float, pr.Frame]]) -> list[tuple[float, pr.Frame]]:
        f = self.faults
        if not (f.silent or f.drop_fraction > 0 or f.delay or f.corrupt_next > 0):
            return out                   # nothing injected: every reply as it is (the loop's common case)
        res = []
        for due, fr in out:
            src = pr.parse_id(fr.arbitration_id).src
            if 1 <= src <= 7:
                if src in f.silent:
                    continue
                if f.drop_fraction > 0 and self._rng.random() < f.drop_fraction:
                    continue
                due += f.delay
                if f.corrupt_next > 0:
                    f.corrupt_next -= 1
                    f.corrupted += 1
                    fr = _corrupt(fr)
            res.append((due, fr))
        return res

    # ------------------------------------------------------------------ time

    def advance_to(self, t: float) -> None:
        """Integrate the arm up to time t (semi-implicit Euler at ``sim_dt``) and run the timed checks."""
        with self.lock:
            dt = self.params.sim_dt
            inputs = None
            while self.t + dt <= t + 1e-12:
                # the pucks' state changes only when a frame arrives (never inside this loop) or a timer fires
                if inputs is None:
                    inputs = self._motor_inputs()
                self._step(dt, inputs)
                self.t += dt
                if self._timers():
                    inputs = None
            if t > self.t:   # keep the clock exact; the remainder is integrated on the next call
                self._timers(t)

    def skip_to(self, t: float) -> None:
        """Jump the clock to t without integrating (the arm freezes): used when a slow host falls behind."""
        with self.lock:
            if t > self.t:
                self._timers(t)
                self.t = t
                self._last_points = None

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
        raw = np.array(self._p_raw if self._p_raw is not None else self._all_raw_counts(), dtype=float)
        q_seen = self._m2jp @ (arm.TWO_PI * raw / self._cts())
        self._pin.forwardKinematics(self.model, self.data, q_seen)
        oMi = self.data.oMi
        pts = [oMi[j].translation.tolist() for j in self._vel_frames]     # two points: plain floats
        last = self._last_points
        if last is not None:
            dt = self.t - last[0]
            if dt > 1e-6:
                self.cartesian_speed = max(math.dist(p, o) for p, o in zip(pts, last[1])) / dt
        self._last_points = (self.t, pts)
        s = self.safety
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

    def _cts(self) -> np.ndarray:
        key = tuple(p.props["CTS"] for p in self.pucks.values())
        if key != self._cts_key:         # CTS is an EEPROM constant: built once (again only if a set changed it)
            self._cts_key, self._cts_arr = key, np.array(key, dtype=float)
        return self._cts_arr

    def motor_torque(self) -> np.ndarray:
        """Motor torques the pucks apply now [N·m]: the packed command in TORQUE mode, clamped to MT."""
        out = np.zeros(arm.DOF)
        for i, p in enumerate(self.pucks.values()):
            if p.powered and p.stat == STAT_READY and p.props["MODE"] == MODE_TORQUE:
                mt = abs(p.props["MT"])
                out[i] = max(-mt, min(mt, p.torque_cmd)) / p.props["IPNM"]
        return out

    def _motor_inputs(self) -> tuple[np.ndarray, Optional[np.ndarray]]:
        """(joint torque from the pucks' motor torques, the idle brake's joint damping matrix or None) as the
        pucks are now: a puck in TORQUE mode applies its packed command clamped to MT; in IDLE/E-stop its motor
        windings brake resistively (§5 "Idle behaviour")."""
        tm = [0.0] * arm.DOF
        braking = [0.0] * arm.DOF
        for i, p in enumerate(self.pucks.values()):
            props = p.props
            if p.powered and p.stat == STAT_READY and props["MODE"] == MODE_TORQUE:
                mt = abs(props["MT"])
                tm[i] = max(-mt, min(mt, p.torque_cmd)) / props["IPNM"]
            else:
                braking[i] = 1.0
        tau = self._j2mpT @ np.array(tm)
        brake = None
        if any(braking):
            brake = self._j2mpT @ ((self._brake_m * np.array(braking))[:, None] * self.j2mp)
        return tau, brake

    def _step(self, dt: float, inputs: Optional[tuple] = None) -> None:
        tau_m, brake = self._motor_inputs() if inputs is None else inputs
        self.applied_joint_torque = tau_m
        v, q = self.v, self.q
        # the 7-element friction and stop terms in Python floats (cheaper than a dozen numpy calls); ABA in C++
        vl, ql = v.tolist(), q.tolist()
        inv_eps, tanh = self._inv_eps, math.tanh
        tau = [t - c * x - k * tanh(x * inv_eps) for t, c, k, x in zip(tau_m.tolist(), self._visc_l, self._coul_l, vl)]
        if brake is not None:
            tau = [t - b for t, b in zip(tau, (brake @ v).tolist())]
        # mechanical stops: a stiff spring-damper outside the limits
        up, lo = self._upper_l, self._lower_l
        if any(map(operator.gt, ql, up)) or any(map(operator.lt, ql, lo)):
            k, d = self._stop_k_l, self._stop_d_l
            for j, (qj, vj) in enumerate(zip(ql, vl)):
                if qj > up[j]:
                    tau[j] -= k[j] * (qj - up[j]) + d[j] * max(vj, 0.0)
                elif qj < lo[j]:
                    tau[j] -= k[j] * (qj - lo[j]) + d[j] * min(vj, 0.0)
        a = self._pin.aba(self.model, self.data, q, v, np.array(tau))
        v = v + dt * a               # semi-implicit Euler: velocity first, then position with the new velocity
        q = q + dt * v
        self.v, self.q = v, q
        if not math.isfinite(float(v.sum()) + float(q.sum())):   # NaN or inf anywhere (inf - inf is NaN)
            raise FloatingPointError("the simulated arm diverged: reduce sim_dt")


def _corrupt(fr: pr.Frame) -> pr.Frame:
    """A reply the host must reject: a position reply cut to 2 bytes, a property reply with byte 1 ≠ 0."""
    cid = pr.parse_id(fr.arbitration_id)
    if cid.dst == pr.GROUP_POSITION:
        return pr.Frame(fr.arbitration_id, fr.data[:2])
    d = bytearray(fr.data)
    if len(d) >= 2:
        d[1] = 0x5A
    return pr.Frame(fr.arbitration_id, bytes(d))


# --------------------------------------------------------------------------- on a python-can bus

class FakeWam:
    """Runs a :class:`SimWam` over a python-can bus (``virtual`` in tests, ``socketcan`` on vcan0).

    Stepped use (deterministic): call :meth:`poll` with the simulated time. Threaded use: :meth:`start`. Its
    clock is either the wall clock (mapped onto the simulation's) or, with ``tick_period``, the host's position
    requests: each one advances the simulation by exactly one control period, so a host that is slow, or a
    reply late in wall time, changes nothing the arm does (the driver then runs on the same simulated time,
    ``wam_driver`` ``sim_time``). Before the first position request (start-up) the clock follows the wall clock, so
    pucks boot; so it does again once no request has come for ``free_after`` wall seconds (a stopped host: the
    heartbeat then lapses). That is long, because a live host in lockstep may wait that long for its controller
    (a slow host planning a move) and its simulated time must stand still meanwhile.
    (The in-process simulation is not this class: it is the bus backend ``sim``, :mod:`cts_ros.wam.bus`.)
    """

    def __init__(self, bus, sim: SimWam, max_catchup: float = 0.05, clock: Callable[[], float] = time.monotonic,
                 tick_period: Optional[float] = None, free_after: float = 60.0):
        self.bus = bus
        self.clock = clock               # the wall clock that threaded use maps onto simulation time
        self.max_catchup = max_catchup   # wall-clock threaded use: never integrate more than this backlog at once
        self.sim = sim
        if tick_period is not None and not tick_period > 0:
            raise ValueError(f"tick_period must be > 0, got {tick_period}")
        self.tick_period = tick_period
        self.free_after = free_after
        self._pending: list[tuple[float, pr.Frame]] = []
        self._thread: Optional[threading.Thread] = None
        self._stop = threading.Event()
        self.sent = 0
        self.send_errors = 0
        self._clock_base: Optional[tuple[float, float]] = None
        self._wall_mark: Optional[float] = None       # tick clock: the wall time the simulated clock last moved at
        self._last_request_wall: Optional[float] = None

    def poll(self, now: float, timeout: float = 0.0, advance_first: bool = True) -> int:
        """Take every frame waiting on the bus (waiting up to ``timeout`` for the first), handle it, send the
        replies that are due, and integrate the arm to ``now``. Returns the number of frames taken.

        ``advance_first`` (stepped use): integrate to ``now`` before answering, so replies show the arm at
        ``now``. The thread answers first and integrates afterwards, as a puck samples its encoder at once;
        a slow host then delays the dynamics, not the replies."""
        n = 0
        if advance_first:
            self.sim.advance_to(now)
        msg = self.bus.recv(timeout=timeout) if timeout > 0 else self.bus.recv(timeout=0.0)
        while msg is not None:
            if not msg.is_error_frame:
                t = now if advance_first else None
                self._pending.extend(self.sim.handle(pr.from_message(msg), t, is_extended=msg.is_extended_id,
                                                     is_remote=msg.is_remote_frame))
            n += 1
            msg = self.bus.recv(timeout=0.0)
        self.flush(now)
        if not advance_first:
            self.sim.advance_to(now)
        return n

    def flush(self, now: float) -> None:
        if not self._pending:
            return
        self._pending.sort(key=lambda x: x[0])
        while self._pending and self._pending[0][0] <= now + 1e-9:
            _, fr = self._pending.pop(0)
            try:
                self.bus.send(pr.to_message(fr))
                self.sent += 1
            except Exception as e:  # noqa: BLE001 - a full queue must not kill the fake
                self.send_errors += 1
                log.warning("fake_wam send failed: %s", e)

    # ------------------------------------------------------------------ the host's ticks as the clock

    def poll_ticks(self, timeout: float = 0.0) -> int:
        """Tick-clock use (``tick_period``): take the frames waiting on the bus, each at the simulated time it
        arrives at (a position request first moves the clock one period on), answer at once."""
        n = 0
        msg = self.bus.recv(timeout=timeout)
        while True:
            wall = self.clock()
            self._follow_wall(wall)
            if msg is None:
                break
            if not msg.is_error_frame:
                frame = pr.from_message(msg)
                if self._is_position_request(frame, msg):
                    if self._last_request_wall is not None and wall - self._last_request_wall <= self.free_after:
                        self.sim.advance_to(self.sim.t + self.tick_period)
                    self._last_request_wall = wall
                self._pending.extend(self.sim.handle(frame, self.sim.t, is_extended=msg.is_extended_id,
                                                     is_remote=msg.is_remote_frame))
                self.flush(self.sim.t)
            n += 1
            msg = self.bus.recv(timeout=0.0)
        self.flush(self.sim.t)
        return n

    def _follow_wall(self, wall: float) -> None:
        """No host loop (no position request for free_after wall seconds): the clock follows the wall clock."""
        mark, self._wall_mark = self._wall_mark, wall
        if mark is None:
            return
        if self._last_request_wall is None or wall - self._last_request_wall > self.free_after:
            self.sim.advance_to(self.sim.t + max(0.0, min(wall - mark, self.max_catchup)))

    def _is_position_request(self, frame: pr.Frame, msg) -> bool:
        if len(frame.data) != 1 or msg.is_extended_id or msg.is_remote_frame:
            return False
        try:
            cid = pr.parse_id(frame.arbitration_id)
        except pr.ProtocolError:
            return False
        with self.sim.lock:
            return self.sim._is_p_get(frame, cid)

    # ------------------------------------------------------------------ threaded

    def now(self) -> float:
        """Simulation time (mapped from the wall clock in wall-clock threaded use)."""
        base = self._clock_base
        if base is None or self.tick_period is not None:
            return self.sim.t
        return base[1] + (self.clock() - base[0])

    def start(self, idle_wait: float = 0.0005) -> None:
        if self._thread is not None:
            return
        self._stop.clear()
        self._clock_base = (self.clock(), self.sim.t)
        target = self._run_ticks if self.tick_period is not None else self._run
        self._thread = threading.Thread(target=target, args=(idle_wait,), name="fake_wam", daemon=True)
        self._thread.start()

    def _run(self, idle_wait: float) -> None:
        while not self._stop.is_set():
            wait = idle_wait
            if self._pending:
                wait = max(0.0, min(wait, self._pending[0][0] - self.now()))
            try:
                now = self.now()
                if now - self.sim.t > self.max_catchup:
                    self.sim.skip_to(now - self.max_catchup)
                self.poll(now, timeout=wait, advance_first=False)
            except Exception:  # noqa: BLE001
                if self._stop.is_set():
                    break
                log.exception("fake_wam loop error")
                time.sleep(0.01)

    def _run_ticks(self, idle_wait: float) -> None:
        # frames wait in the socket; the loop blocks on them (idle_wait bounds the wait so the wall-following
        # clock and the stop flag are looked at)
        while not self._stop.is_set():
            try:
                self.poll_ticks(timeout=max(idle_wait, 0.01))
            except Exception:  # noqa: BLE001
                if self._stop.is_set():
                    break
                log.exception("fake_wam loop error")
                time.sleep(0.01)

    def stop(self) -> None:
        if self._thread is None:
            return
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._thread = None
        self._clock_base = None

    def __enter__(self) -> "FakeWam":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
