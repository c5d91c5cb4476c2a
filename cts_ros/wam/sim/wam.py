"""The simulated WAM: seven motor pucks, the safety module and the arm's dynamics on one CAN bus. No ROS.

:class:`SimWam` is the pure core: feed it host frames with :meth:`SimWam.handle` and it returns the replies with
the time they are due; :meth:`SimWam.advance_to` integrates the arm. It checks every host frame against the
protocol (:attr:`SimWam.violations`) and can break on purpose (:class:`FaultInjection`). The arm is
:class:`~cts_ros.wam.sim.dynamics.ArmDynamics`, the safety module
:class:`~cts_ros.wam.sim.safety.SafetyModule`. In-process, the simulated WAM is a bus backend of its own
(``can_interface: sim``, :class:`cts_ros.wam.bus.SimBus`); over a real bus, :class:`~cts_ros.wam.sim.runner.FakeWam`
runs it.

§ numbers refer to the WAM CAN fact sheet (barrett-wam-can.md).
"""
from __future__ import annotations

import logging
import random
import threading
from collections import deque
from dataclasses import dataclass, field
from typing import Iterable, Optional, Sequence

import numpy as np

from .. import arm
from .. import protocol as pr
from ..properties import ROLE_OPT_JOINT_ENCODER, STAT_READY, STAT_RESET
from ..protocol import MODE_IDLE, MODE_TORQUE
from ..validation import HostFrameRules, validate_host_frame
from .devices import Device, PEN_SAFE, PEN_WARNING, PuckSpec, SafetySpec, SimPuck, SimSafety, default_pucks
from .dynamics import ArmDynamics, SimParams
from .safety import SafetyModule

log = logging.getLogger(__name__)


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

    Args:
        maxlen: the most frames kept; None: all.
    """

    def __init__(self, maxlen: Optional[int] = None):
        self.maxlen = maxlen
        self._t: deque = deque(maxlen=maxlen)
        self._id: deque = deque(maxlen=maxlen)
        self._data: deque = deque(maxlen=maxlen)

    def append(self, item: tuple) -> None:
        """Log one ``(t, Frame)``."""
        t, frame = item
        self._t.append(t)
        self._id.append(frame.arbitration_id)
        self._data.append(frame.data)

    def clear(self) -> None:
        """Forget every frame."""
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
    """A host frame that broke the protocol: when, which, and why."""

    t: float
    frame: pr.Frame
    reason: str

    def __str__(self) -> str:
        return f"t={self.t:.4f} {self.frame.arbitration_id:03X}#{self.frame.data.hex().upper()}: {self.reason}"


_UNSEEN = object()     # a get whose verdict is not kept yet
_position_reply_frame = pr.position_reply


def _reply_id(reply: tuple) -> int:
    return reply[1][0]     # (due, Frame): the frame's arbitration ID


# --------------------------------------------------------------------------- the simulated arm

class SimWam(ArmDynamics, SafetyModule):
    """Seven pucks, the safety module and the arm, stepped with explicit times (seconds, any origin).

    Args:
        model: the pinocchio model of the arm (copied: the rotors' inertia is added to it).
        pucks: the 7 motor pucks; None: :func:`~cts_ros.wam.sim.devices.default_pucks`.
        safety: the safety module; None: the defaults.
        params: dynamics and puck behaviour; None: the defaults.
        faults: fault injection; None: none.
        t0: the start time [s].

    Raises:
        ValueError: not pucks 1..7, a model without 7 DOF, or ``sim_dt`` too large to be stable.
    """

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
        self._puck_list = list(self.pucks.values())        # pucks 1..7 in order
        self._booting = False      # some device has a boot_done_at pending (_timers looks only then)
        self._p_raw: Optional[list] = None   # raw counts while a position request is handled
        self.violations: list[Violation] = []
        self.received = FrameLog(maxlen=200000)   # (t, Frame) of every host frame, for tests
        self._targets: dict[int, list] = {}       # CAN ID -> the devices it reaches (cleared by every set)
        self._cts_key: Optional[tuple] = None
        self._rules_cache: Optional[HostFrameRules] = None
        self._cts_arr = np.zeros(arm.DOF)
        self._get_verdicts: dict[tuple, Optional[str]] = {}   # a get's validation, by (ID, bytes, ext, remote)
        self.lock = threading.RLock()
        self.t = float(t0)

        self._init_dynamics(model)
        self._init_safety()
        self.position_requests = 0
        self.torque_frames = 0
        self._wire_free = self.t      # the simulated wire is busy until then (SimParams.bit_rate)
        self._frame_times: dict[float, list] = {}   # bit rate -> each DLC's time on the wire [s]
    # ------------------------------------------------------------------ frames in

    def _violate(self, frame: pr.Frame, reason: str) -> None:
        self.violations.append(Violation(self.t, frame, reason))
        log.debug("protocol violation: %s", self.violations[-1])

    def handle(self, frame: pr.Frame, t: Optional[float] = None, is_extended: bool = False,
               is_remote: bool = False) -> list[tuple[float, pr.Frame]]:
        """Process one frame the host sent; a frame that breaks the protocol is logged in :attr:`violations`.

        Args:
            frame: the host's frame.
            t: its time [s]: the arm is first integrated to it; None: now (``self.t``).
            is_extended: it has a 29-bit ID.
            is_remote: it is a remote frame.

        Returns:
            The replies as ``[(due_time, reply_frame), …]`` (after fault injection).
        """
        with self.lock:
            if t is not None and t > self.t:     # advance_to(t) does nothing otherwise (the torque frames' case)
                self.advance_to(t)
            log_ = self.received
            if type(log_) is FrameLog:    # FrameLog.append, written out (three frames a tick)
                log_._t.append(self.t)
                log_._id.append(frame.arbitration_id)
                log_._data.append(frame.data)
            else:
                log_.append((self.t, frame))
            # shape errors: the frame is dropped; limit errors (torque over TL2): logged, and still delivered,
            # because the real pucks and safety module would act on it. A get is the same bytes every tick (the
            # position request): its verdict is kept
            data, arb = frame.data, frame.arbitration_id
            if len(data) == 1:
                key = (arb, data, is_extended, is_remote)
                reason = self._get_verdicts.get(key, _UNSEEN)
                if reason is _UNSEEN:
                    reason = self._get_verdicts[key] = validate_host_frame(arb, data, self._rules(),
                                                                           is_extended=is_extended,
                                                                           is_remote=is_remote)
            else:
                reason = validate_host_frame(arb, data, self._rules(), is_extended=is_extended, is_remote=is_remote)
            if reason:
                shape = validate_host_frame(arb, data, HostFrameRules(torque_limit=None),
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
                self._on_wire(self.t, 8)
                self._packed_torque(frame, targets)
                return []
            p_get = len(frame.data) == 1 and self._is_p_get(frame, cid)
            # a position request starts a cycle: the wire is the host's from then on (the simulated clock stands
            # still while a host waits for a reply, so what queued before is time already gone by)
            host_end = self._on_wire(self.t, len(data), fresh=p_get)
            if p_get:
                self._last_position_request = self.t     # the heartbeat's last position request
                self.position_requests += 1
                # every puck's reading at this instant, once for the replies and the safety module's check
                self._p_raw = self._all_raw_counts()
            try:
                # P's number, looked up once per firmware: a ready device answers from its (type, VERS)'s table, so
                # the pair says when the table changes without Device.table's property call on every puck
                last_kind, is_p = None, False
                now, raw, header = self.t, self._p_raw, self.params.position_header
                for dev in targets:
                    if p_get and type(dev) is SimPuck and dev.powered and dev.boot_done_at is None and \
                            dev.stat == STAT_READY:
                        kind = (dev.vers, dev.puck_type)
                        if kind != last_kind:
                            last_kind, is_p = kind, dev.table.get("P") == data[0]
                        if is_p:
                            # _device_frame's answer, directly: _position_reply, written out (seven a tick)
                            i = dev.node_id - 1
                            sec = None
                            if dev.role & ROLE_OPT_JOINT_ENCODER:
                                jc = arm.JOINT_ENCODER_COUNTS[i]
                                sec = int(round(self.q[i] * jc / arm.TWO_PI)) if jc else 0
                            out.append((now, _position_reply_frame(dev.node_id, raw[i] + dev.offset, sec, header)))
                            continue
                    out.extend(self._device_frame(dev, frame, cid))
                if p_get:
                    self._check_velocity()
            finally:
                self._p_raw = None
            return self._apply_reply_faults(self._schedule(out, host_end))

    def _on_wire(self, t: float, dlc: int, fresh: bool = False) -> float:
        """A frame of ``dlc`` bytes takes the simulated wire from ``t`` (or once it is free; ``fresh``: from ``t``
        whatever queued before); returns its end."""
        rate = self.params.bit_rate
        if not rate:
            return t
        begin = t if fresh or t > self._wire_free else self._wire_free
        self._wire_free = begin + pr.frame_bits(dlc) / rate
        return self._wire_free

    def _schedule(self, out: list, host_end: float) -> list:
        """The replies' due times on a 1 Mbit/s bus (§9): the pucks answer ``turnaround`` after the request has
        been received, then the replies follow one another on the wire, lowest CAN ID first (arbitration)."""
        rate = self.params.bit_rate
        if not out or not rate:
            return out
        start = host_end + self.params.turnaround
        # _on_wire(max(start, free), dlc) for each reply in turn, written out (seven a tick)
        free = self._wire_free
        times = self._frame_times.get(rate)
        if times is None:
            times = self._frame_times[rate] = [pr.frame_bits(dlc) / rate for dlc in range(9)]
        res = []
        for _, fr in (sorted(out, key=_reply_id) if len(out) > 1 else out):
            free = (start if start > free else free) + times[len(fr.data)]
            res.append((free, fr))
        self._wire_free = free
        return res

    def _rules(self) -> HostFrameRules:
        # the host's torques must stay within the safety module's TL2 (§7.1): above it the arm faults
        tl2 = self.safety.props["TL2"]
        limit = tl2 if tl2 < pr.MAX_PUCK_TORQUE else pr.MAX_PUCK_TORQUE     # min(MAX_PUCK_TORQUE, TL2)
        if self._rules_cache is None or self._rules_cache.torque_limit != limit:
            self._rules_cache = HostFrameRules(t_prop=None, torque_limit=limit)
        return self._rules_cache

    def _is_p_get(self, frame: pr.Frame, cid: pr.CanId) -> bool:
        p1 = self.pucks[1]
        return p1.stat == STAT_READY and frame.data[0] == p1.table.get("P") and (
            (cid.group and cid.dst in p1.groups()) or (not cid.group and 1 <= cid.dst <= 7))

    def _device_frame(self, dev: Device, frame: pr.Frame, cid: pr.CanId) -> list[tuple[float, pr.Frame]]:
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

    def _packed_torque(self, frame: pr.Frame, targets: Iterable[Device]) -> None:
        t_prop, vals = pr.decode_packed_torques(frame.data)
        self.torque_frames += 1
        last_kind, t_num = None, None
        safety = self.safety
        for dev in targets:
            if dev is safety:      # the one SimSafety on the bus
                # §7.1: the module checks the commanded torques against TL1 (warning) and TL2 (fault)
                a, b, c, d = vals
                worst = max(-a if a < 0 else a, -b if b < 0 else b, -c if c < 0 else c, -d if d < 0 else d)
                if worst > dev.props["TL2"]:
                    self._fault("TORQUE")
                elif worst > dev.props["TL1"] and dev.fields["TORQUE"] == PEN_SAFE:
                    dev.fields["TORQUE"] = PEN_WARNING
                continue
            if not dev.powered or dev.stat != STAT_READY or dev.boot_done_at is not None:
                continue
            kind = (dev.vers, dev.puck_type)     # T's number, looked up once per firmware (a ready device's table)
            if kind != last_kind:
                last_kind, t_num = kind, dev.table.get("T")
            if t_prop != t_num:
                self._violate(frame, f"packed torque header {frame.data[0]:#04x} does not name T of puck {dev.node_id}")
                continue
            slot = dev.props.get("PIDX", 0)
            if 1 <= slot <= 4:
                dev.torque_cmd = vals[slot - 1]

    # ------------------------------------------------------------------ frames out
    def _position_reply(self, p: SimPuck) -> pr.Frame:
        # seven a tick: has_joint_encoder and _raw_counts written out here (two calls fewer per reply)
        i = p.node_id - 1
        sec = None
        if p.role & ROLE_OPT_JOINT_ENCODER:
            jc = arm.JOINT_ENCODER_COUNTS[i]
            sec = int(round(self.q[i] * jc / arm.TWO_PI)) if jc else 0
        raw = self._p_raw if self._p_raw is not None else self._all_raw_counts()
        return pr.position_reply(p.node_id, raw[i] + p.offset, sec, self.params.position_header)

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


def _corrupt(fr: pr.Frame) -> pr.Frame:
    """A reply the host must reject: a position reply cut to 2 bytes, a property reply with byte 1 ≠ 0."""
    cid = pr.parse_id(fr.arbitration_id)
    if cid.dst == pr.GROUP_POSITION:
        return pr.Frame(fr.arbitration_id, fr.data[:2])
    d = bytearray(fr.data)
    if len(d) >= 2:
        d[1] = 0x5A
    return pr.Frame(fr.arbitration_id, bytes(d))


